"""Retargeting mocap onto our 20-joint chain (the pose database's input, paper Sect. 2).

Our joints on a CMU-style source skeleton
-----------------------------------------
Every one of our joints is a point on one source bone, ``head + f * (tail - head)``
(:data:`JOINT_POINTS`, bones named by their CMU ASF role; BVH names are resolved through
:data:`ROLE_ALIASES`):

==============  ===========================  ==========================================
our joint       point                        note
==============  ===========================  ==========================================
HipCenter       root                         the source root
Spine           end of lowerback             BVH: start of Spine
ShoulderCenter  start of lowerneck           = end of thorax, the base of the neck
Head            middle of head               the Kinect head joint is inside the head
ShoulderX       start of humerus             BVH: start of LeftArm
ElbowX          start of radius              BVH: start of LeftForeArm
WristX          start of hand                the anatomical wrist, see below
HandX           middle of hand               the palm
HipX            start of femur               BVH: start of LeftUpLeg
KneeX           start of tibia
AnkleX          start of foot
FootX           end of foot                  = start of the toes, the ball of the foot
==============  ===========================  ==========================================

The wrist: in the CMU skeletons the forearm is two bones, ``lradius`` and ``lwrist``
(cgspeed's BVH ``LeftForeArm`` and ``LeftHand``).  ``lwrist``'s single dof turns it about
its own axis (the forearm's twist), so it always continues ``lradius`` in a straight line
(checked on all 77,754 frames of the data: 0.00 degrees).  The hand bends at the start of
``lhand`` (up to 90 degrees), which is therefore the anatomical wrist; the start of
``lwrist`` is 9-10 cm up the forearm.

The method
----------
For our bone parent(c) -> c, let ``r`` be its rest vector, ``s0`` the rest vector and
``s(t)`` the current vector between the two source points, and ``D(t)`` the world rotation
(from rest) of the source bone the segment belongs to (its *twist bone*: the bone the
point lies on, or its parent when the point is the bone's start).  Then the bone's world
rotation is ::

    W = Delta(t) @ D(t) @ A,    A = rotation_between(r, s0),
    Delta(t) = rotation_between(D(t) @ A @ r, s(t))

``A`` aligns the rest poses once, ``D`` carries the source bone's swing *and twist* (a
forearm twist turns our forearm and so the hand), and the minimal correction ``Delta``
(the identity when the segment is a single rigid bone) makes our bone point exactly along
the source's.  The root's orientation is the source root's, ``W_0 = D_root @ A_0``, with
``A_0`` the rotation that best maps our rest hip and spine vectors onto the source's.
Local rotations follow from ``R_c = W_parent^T W_c``.  Joint positions then follow the
source's directions exactly while keeping our bone lengths.

Root position: the source root's path scaled by ``root_scale`` (by default the ratio of
the leg lengths, ours over the source's, each measured as :func:`hip_height`), about the
world origin, so that with the floor at y = 0 the retargeted feet stay on the floor and
the strides fit the legs.  The scaling is exact for a body whose every leg bone has the
same ratio to the source's; otherwise the feet float or sink by the difference (with
+-10 % random bone scales on 02_01, 02_06, 01_01, 03_03: median 1-7 mm).  The hip height
did better there than the summed thigh and shin lengths (median 2-19 mm), because it
also counts the drop from the pelvis to the hip joints and the height of the ankles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from depthpose.motion.clip import Motion, MotionFormatError, SourceMotion
from depthpose.skeleton import JOINT_INDEX, JOINT_NAMES, N_JOINTS, PARENTS

#: Each of our joints as (source bone role, fraction from the bone's start to its end).
JOINT_POINTS: dict[str, tuple[str, float]] = {
    "HipCenter": ("root", 0.0),
    "Spine": ("lowerback", 1.0),
    "ShoulderCenter": ("lowerneck", 0.0),
    "Head": ("head", 0.5),
    **{
        joint.format(side=side): (role.format(s=side[0].lower()), f)
        for side in ("Left", "Right")
        for joint, role, f in (
            ("Shoulder{side}", "{s}humerus", 0.0),
            ("Elbow{side}", "{s}radius", 0.0),
            ("Wrist{side}", "{s}hand", 0.0),
            ("Hand{side}", "{s}hand", 0.5),
            ("Hip{side}", "{s}femur", 0.0),
            ("Knee{side}", "{s}tibia", 0.0),
            ("Ankle{side}", "{s}foot", 0.0),
            ("Foot{side}", "{s}foot", 1.0),
        )
    },
}


def _sided(left: tuple[str, ...]) -> dict[str, tuple[str, ...]]:
    """The aliases of a left-side role and of its mirror (l -> r, Left -> Right)."""
    role, *names = left
    return {role: (role, *names), "r" + role[1:]: ("r" + role[1:], *(n.replace("Left", "Right") for n in names))}


#: The names a role goes by, tried in order (case-insensitive, ignoring a ``prefix:``
#: namespace): the CMU ASF name, cgspeed's BVH name, then other common BVH names.  Order
#: matters where a name means different things in different conventions: ``LeftShoulder``
#: is the clavicle next to ``LeftArm`` (cgspeed) but the upper arm next to ``LeftCollar``;
#: ``LeftHand`` is the distal forearm next to ``LeftFingerBase`` (cgspeed) but the hand
#: otherwise.
ROLE_ALIASES: dict[str, tuple[str, ...]] = {
    "lowerback": ("lowerback", "LowerBack"),
    "lowerneck": ("lowerneck", "Neck"),
    "head": ("head", "Head"),
    **_sided(("lhumerus", "LeftArm", "LeftUpArm", "LeftShoulder")),
    **_sided(("lradius", "LeftForeArm", "LeftLowArm", "LeftElbow")),
    **_sided(("lhand", "LeftFingerBase", "LeftHand", "LeftWrist")),
    **_sided(("lfemur", "LeftUpLeg", "LeftHip", "LeftThigh", "LeftUpperLeg")),
    **_sided(("ltibia", "LeftLeg", "LeftKnee", "LeftShin", "LeftLowerLeg")),
    **_sided(("lfoot", "LeftFoot", "LeftAnkle")),
}

_FEET = np.array([JOINT_INDEX[n] for n in ("AnkleLeft", "AnkleRight", "FootLeft", "FootRight")])
#: Bones that keep OUR rest direction and only turn, relative to their parent, as their
#: source bone turns relative to its parent (no alignment ``A``, no correction ``Delta``).
#: These are the short offsets whose rest direction depends on the skeleton's proportions
#: rather than on the pose: CMU's root
#: sits ~10 cm higher above the hip joints than MakeHuman's pelvis, and its neck base higher
#: above the shoulders, so matching the source's direction tilts our pelvis sides by ~35
#: degrees and drops our shoulders by ~40 degrees in every frame: a deformed body that also
#: breaks the joint limits.  The hip sides are rigid with the root; the clavicles shrug as
#: the source's do.
OWN_DIRECTION_JOINTS: tuple[str, ...] = ("HipLeft", "HipRight", "ShoulderLeft", "ShoulderRight")
_OWN_DIRECTION = np.array([JOINT_INDEX[n] for n in OWN_DIRECTION_JOINTS])

_ROOT_FRAME_JOINTS = np.array([JOINT_INDEX[n] for n in ("HipLeft", "HipRight", "Spine")])
#: Vectors shorter than this (metres) have no direction: no rotation is derived from them.
_MIN_LENGTH_M = 1e-9


@dataclass(frozen=True)
class JointMap:
    """Our 20 joints resolved on one source skeleton.

    Attributes
    ----------
    point_bone : (20,) int64
        Source bone carrying each joint.
    fraction : (20,) float64
        Position along that bone, 0 = its start, 1 = its end.
    twist_bone : (20,) int64
        Source bone whose rotation the bone parent(c) -> c follows (for the root: the root).
    bone_names : tuple of str, (20,)
        Name of ``point_bone``, for messages.
    """

    point_bone: np.ndarray
    fraction: np.ndarray
    twist_bone: np.ndarray
    bone_names: tuple[str, ...]

    def points(self, heads: np.ndarray, tails: np.ndarray) -> np.ndarray:
        """(..., 20, 3) our joints from source bone ``heads``, ``tails`` (..., B, 3)."""
        h = heads[..., self.point_bone, :]
        return h + self.fraction[:, None] * (tails[..., self.point_bone, :] - h)


def _normalise_name(name: str) -> str:
    return name.rsplit(":", 1)[-1].lower()


def map_joints(bone_names: tuple[str, ...], parents: np.ndarray, *, source: str = "skeleton") -> JointMap:
    """Find our 20 joints on a source skeleton (see the module docstring).

    Parameters
    ----------
    bone_names : tuple of str, (B,)
        Source bone names; bone 0 is the root.
    parents : (B,) int
        Parent of every bone, -1 for the root.
    source : str, keyword-only
        The skeleton's file name, for messages.

    Raises
    ------
    MotionFormatError
        An unknown skeleton: a role no bone answers to, or bones that do not hang together
        as our chain does (e.g. the hand not below the elbow).
    """
    parents = np.asarray(parents, dtype=np.int64)
    lookup: dict[str, int] = {}
    for i, name in enumerate(bone_names):
        lookup.setdefault(_normalise_name(name), i)
    taken: set[int] = set()
    role_bone: dict[str, int] = {"root": 0}
    missing = []
    for role, names in ROLE_ALIASES.items():
        found = [
            lookup[_normalise_name(n)]
            for n in names
            if _normalise_name(n) in lookup and lookup[_normalise_name(n)] not in taken
        ]
        if found:
            role_bone[role] = found[0]
            taken.add(found[0])
        else:
            missing.append(f"{role} ({'/'.join(names[1:3])})")
    if missing:
        raise MotionFormatError(source, None, f"no bone for {', '.join(missing)}; bones are {', '.join(bone_names)}")

    point_bone = np.empty(N_JOINTS, dtype=np.int64)
    fraction = np.empty(N_JOINTS)
    twist_bone = np.empty(N_JOINTS, dtype=np.int64)
    for c, joint in enumerate(JOINT_NAMES):
        role, f = JOINT_POINTS[joint]
        b = role_bone[role]
        point_bone[c], fraction[c] = b, f
        # A bone's start is its parent's end: a segment ending there belongs to the parent.
        twist_bone[c] = parents[b] if f == 0.0 and b != 0 else b

    def is_below(bone: int, ancestor: int) -> bool:
        while bone >= 0 and bone != ancestor:
            bone = parents[bone]
        return bone == ancestor

    for c in range(1, N_JOINTS):
        p = PARENTS[c]
        if not is_below(int(point_bone[c]), int(twist_bone[p])):
            raise MotionFormatError(
                source,
                None,
                f"{JOINT_NAMES[c]} (on {bone_names[point_bone[c]]}) is not "
                f"below {bone_names[twist_bone[p]]}, where {JOINT_NAMES[p]} is",
            )
    return JointMap(
        point_bone=point_bone,
        fraction=fraction,
        twist_bone=twist_bone,
        bone_names=tuple(bone_names[b] for b in point_bone),
    )


def source_joints(source: SourceMotion) -> np.ndarray:
    """(T, 20, 3) our joints on the source skeleton in every frame (metres, source scale)."""
    return map_joints(source.bone_names, source.parents, source=source.source).points(source.heads, source.tails)


def source_rest_joints(source: SourceMotion) -> np.ndarray:
    """(20, 3) our joints on the source skeleton's rest pose: a rest pose that
    :func:`retarget` reproduces the source on (up to rigid bones, see :func:`retarget`)."""
    jm = map_joints(source.bone_names, source.parents, source=source.source)
    return jm.points(source.rest_heads, source.rest_tails)


def hip_height(rest_joints: np.ndarray) -> float:
    """The leg length of an upright (20, 3) rest pose: the height of HipCenter above the
    lowest ankle or foot joint, metres."""
    rest_joints = np.asarray(rest_joints, dtype=np.float64)
    if rest_joints.shape != (N_JOINTS, 3):
        raise ValueError(f"`rest_joints` must be ({N_JOINTS}, 3), got {rest_joints.shape}")
    height = float(rest_joints[0, 1] - rest_joints[_FEET, 1].min())
    if not height > 0:
        raise ValueError(
            f"`rest_joints` must be upright (+Y up, HipCenter above the feet), "
            f"got HipCenter {height:.3f} m above the lowest foot joint"
        )
    return height


def rotations_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3, 3) the smallest rotations taking directions ``a`` onto ``b`` (..., 3).

    The vectorised :func:`depthpose.geometry.rotation_between`; where either vector is
    shorter than 1e-9 there is no direction and the result is the identity.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a, b = np.broadcast_arrays(a, b)
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    nb = np.linalg.norm(b, axis=-1, keepdims=True)
    degenerate = (na[..., 0] < _MIN_LENGTH_M) | (nb[..., 0] < _MIN_LENGTH_M)
    a = a / np.maximum(na, _MIN_LENGTH_M)
    b = b / np.maximum(nb, _MIN_LENGTH_M)
    v = np.cross(a, b)
    s = np.linalg.norm(v, axis=-1)
    c = np.sum(a * b, axis=-1)
    theta = np.where(degenerate, 0.0, np.arctan2(s, c))
    # Strategy: Rodrigues about v/|v|; opposite directions (|v| -> 0, c < 0) turn by pi
    # about an axis orthogonal to a (any will do), built from a's least aligned basis axis.
    basis = np.eye(3)[np.argmin(np.abs(a), axis=-1)]
    ortho = np.cross(a, basis)
    opposite = (s < 1e-9) & (c < 0.0)
    axis = np.where(opposite[..., None], ortho, v)
    axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-300)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    k = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(axis.shape[:-1] + (3, 3))
    sin, cos = np.sin(theta)[..., None, None], np.cos(theta)[..., None, None]
    return np.eye(3) + sin * k + (1.0 - cos) * (k @ k)


def _best_rotation(ours: np.ndarray, theirs: np.ndarray) -> np.ndarray:
    """(3, 3) rotation R minimising sum |R ours_i - theirs_i|^2 (Kabsch), vectors (n, 3)."""
    u, _, vt = np.linalg.svd(theirs.T @ ours)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def retarget(source: SourceMotion, rest_joints: np.ndarray, *, root_scale: float | None = None) -> Motion:
    """Transfer a source skeleton's motion onto our chain with rest pose ``rest_joints``.

    Bone directions follow the source's exactly (but for :data:`OWN_DIRECTION_JOINTS`),
    bone twists follow the source bones', bone lengths are ours (see the module docstring
    for the method).

    Parameters
    ----------
    source : SourceMotion
        From :func:`depthpose.motion.asf.load_asf_amc` or :func:`depthpose.motion.bvh.load_bvh`.
    rest_joints : (20, 3) float
        Our body's rest pose (metres, +Y up, facing +Z, its left at +X).
    root_scale : float, keyword-only
        Factor on the source root's path; by default ``hip_height(rest_joints) /
        hip_height(source_rest_joints(source))``, 1 when the rest poses agree.

    Raises
    ------
    MotionFormatError
        The source skeleton is not one :func:`map_joints` knows, or its rest pose is not upright.

    Returns
    -------
    Motion
        At the source's frame rate, ``joints`` = our joints on the source
        (:func:`source_joints`).  Segments that span several source bones (the upper
        spine, the neck) change length on the source when those bones bend, ours do not:
        there the positions differ by the change in length, the directions still agree.
    """
    rest_joints = np.asarray(rest_joints, dtype=np.float64)
    if rest_joints.shape != (N_JOINTS, 3) or not np.all(np.isfinite(rest_joints)):
        raise ValueError(f"`rest_joints` must be ({N_JOINTS}, 3) finite, got {rest_joints.shape}")
    jm = map_joints(source.bone_names, source.parents, source=source.source)
    points = jm.points(source.heads, source.tails)  # (T, 20, 3)
    rest_points = jm.points(source.rest_heads, source.rest_tails)  # (20, 3)
    if root_scale is None:
        try:
            source_height = hip_height(rest_points)
        except ValueError:
            raise MotionFormatError(
                source.source, None, "the rest pose is not upright (+Y up, the hips above the feet); pass `root_scale`"
            ) from None
        root_scale = hip_height(rest_joints) / source_height
    elif not (np.isfinite(root_scale) and root_scale > 0):
        raise ValueError(f"`root_scale` must be > 0, got {root_scale!r}")

    child = np.arange(1, N_JOINTS)
    parent = PARENTS[child]
    ours = rest_joints[child] - rest_joints[parent]  # (19, 3) r
    theirs_rest = rest_points[child] - rest_points[parent]  # (19, 3) s0
    theirs = points[:, child] - points[:, parent]  # (T, 19, 3) s(t)
    align = rotations_between(ours, theirs_rest)  # (19, 3, 3) A
    swing_twist = source.rotations[:, jm.twist_bone[child]] @ align  # (T, 19, 3, 3) D A
    predicted = (swing_twist @ ours[:, :, None])[..., 0]  # D A r
    world = np.empty((source.n_frames, N_JOINTS, 3, 3))
    world[:, child] = rotations_between(predicted, theirs) @ swing_twist
    root_align = _best_rotation(
        rest_joints[_ROOT_FRAME_JOINTS] - rest_joints[0], rest_points[_ROOT_FRAME_JOINTS] - rest_points[0]
    )
    world[:, 0] = source.rotations[:, jm.twist_bone[0]] @ root_align
    # The proportion offsets turn relative to their parent as their source bone does.
    src_parent = source.rotations[:, jm.twist_bone[PARENTS[_OWN_DIRECTION]]]
    src_own = source.rotations[:, jm.twist_bone[_OWN_DIRECTION]]
    world[:, _OWN_DIRECTION] = world[:, PARENTS[_OWN_DIRECTION]] @ np.swapaxes(src_parent, -1, -2) @ src_own

    local = np.empty_like(world)
    local[:, 0] = world[:, 0]
    local[:, child] = np.swapaxes(world[:, parent], -1, -2) @ world[:, child]
    return Motion(
        fps=source.fps, root_position=root_scale * points[:, 0], rotations=local, source=source.source, joints=points
    )
