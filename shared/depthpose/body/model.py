"""The skinned body model: a 20-joint chain with a MakeHuman surface mesh (paper Sect. 2).

The chain is :mod:`depthpose.skeleton` with forward kinematics from
:mod:`depthpose.kinematics`.  The mesh is a MakeHuman proxy (``male1591`` by
default, ``female1605`` and ``proxy741`` selectable) fitted to the base mesh, with the
``cmu_mb`` rig's skinning weights carried through the proxy binding and reduced from
the rig's 31 bones to our 20 joints; it is deformed by linear blend skinning.  An
actor of the simulator may also be the base mesh itself (``base``: the skin of
``base.obj``, 13,380 vertices, its own weights reduced the same way).

Model frame: metres, +Y up, the body faces +Z and its left is at +X.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from depthpose.body import makehuman
from depthpose.body.kinect import KINECT_OFFSETS_M, REFERENCE_STATURE_M, kinect_joints
from depthpose.geometry import matrix_to_rotvec
from depthpose.kinematics import forward_kinematics
from depthpose.orientations import Orientations, bone_axes
from depthpose.paths import cache_dir, resolve_data_dir
from depthpose.skeleton import JOINT_INDEX, JOINT_NAMES, N_JOINTS, PARENTS

log = logging.getLogger(__name__)

#: Meshes of a tracking body model: the MakeHuman proxies (at most 1,605 vertices).
MESHES: tuple[str, ...] = ("male1591", "female1605", "proxy741")
#: Meshes of an actor (the simulator's body): the proxies and the base mesh.  The base mesh
#: (13,380 vertices, a smooth closed skin) is an actor only: no tracking model is built from
#: it, so it stays a body unlike the tracker's (a SR4000 frame of it renders in ~2x the time).
ACTOR_MESHES: tuple[str, ...] = MESHES + ("base",)

#: Which of our 20 joints each ``cmu_mb`` rig bone follows.  The rotation stored at a
#: joint turns the bone that ends there (see depthpose.kinematics), so a rig bone is
#: driven by the joint at the END of the segment of our chain that contains it.
RIG_BONE_TO_JOINT: dict[str, str] = {
    "Hips": "HipCenter",
    "LowerBack": "Spine",
    "Spine": "ShoulderCenter",
    "Spine1": "ShoulderCenter",
    "Neck": "Head",
    "Neck1": "Head",
    "Head": "Head",
    **{
        f"{side}{bone}": f"{joint}{side}"
        for side in ("Left", "Right")
        for bone, joint in (
            ("Shoulder", "Shoulder"),
            ("Arm", "Elbow"),
            ("ForeArm", "Wrist"),
            ("Hand", "Hand"),
            ("FingerBase", "Hand"),
            ("HandFinger1", "Hand"),
            ("UpLeg", "Knee"),
            ("Leg", "Ankle"),
            ("Foot", "Foot"),
            ("ToeBase", "Foot"),
        )
    },
    "LThumb": "HandLeft",
    "RThumb": "HandRight",
    "LHipJoint": "HipLeft",
    "RHipJoint": "HipRight",
}


def _rig_joint_positions(rig: makehuman.Rig) -> np.ndarray:
    """Our 20 joints on the MakeHuman rig (metres, model frame).

    Choices: Head is the middle of the head bone (the Kinect head joint sits in the
    head, not at the neck); HandX is the middle of the palm bone (FingerBase); FootX is
    the ball of the foot (start of the toes); Spine is the top of the lower back.
    """
    mid = lambda b: 0.5 * (rig.heads[b] + rig.tails[b])  # noqa: E731
    where = {
        "HipCenter": rig.heads["Hips"],
        "Spine": rig.heads["Spine"],
        "ShoulderCenter": rig.heads["Neck"],
        "Head": mid("Head"),
    }
    for side in ("Left", "Right"):
        where[f"Shoulder{side}"] = rig.heads[f"{side}Arm"]
        where[f"Elbow{side}"] = rig.heads[f"{side}ForeArm"]
        where[f"Wrist{side}"] = rig.heads[f"{side}Hand"]
        where[f"Hand{side}"] = mid(f"{side}FingerBase")
        where[f"Hip{side}"] = rig.heads[f"{side}UpLeg"]
        where[f"Knee{side}"] = rig.heads[f"{side}Leg"]
        where[f"Ankle{side}"] = rig.heads[f"{side}Foot"]
        where[f"Foot{side}"] = rig.heads[f"{side}ToeBase"]
    return np.array([where[name] for name in JOINT_NAMES], dtype=np.float64)


def joint_frames(rest_joints: np.ndarray) -> np.ndarray:
    """(20, 3, 3) anatomical frame per joint, columns (x, y, z) in the model frame.

    ``y`` runs along the joint's bone (parent -> joint), ``x = y x forward`` is the
    flexion axis and ``z = x x y`` the abduction axis; the root's frame is the identity.
    Joint limits are boxes on the rotation vector expressed in this frame.
    """
    rest_joints = np.asarray(rest_joints, dtype=np.float64)
    frames = np.tile(np.eye(3), (N_JOINTS, 1, 1))
    # A bone nearly along the view axis (the feet) takes its flexion axis from +Y instead.
    frames[1:] = bone_axes(rest_joints[1:] - rest_joints[PARENTS[1:]])
    return frames


#: Joint limits in degrees, (x: flexion, y: twist about the bone, z: abduction) each as
#: (low, high), on the rotation vector in the joint's frame (see `joint_frames`).  Wide
#: where anatomy is; checked against the CMU mocap in tests/body/test_limits.py.
JOINT_LIMITS_DEG: dict[str, tuple[tuple[float, float], ...]] = {
    "Spine": ((-45, 80), (-40, 40), (-35, 35)),
    "ShoulderCenter": ((-40, 45), (-40, 40), (-35, 35)),
    "Head": ((-60, 60), (-80, 80), (-45, 45)),
    "ShoulderLeft": ((-30, 30), (-20, 20), (-30, 30)),
    "ShoulderRight": ((-30, 30), (-20, 20), (-30, 30)),
    "ElbowLeft": ((-180, 180), (-100, 100), (-180, 180)),
    "ElbowRight": ((-180, 180), (-100, 100), (-180, 180)),
    # The forearm twists about itself; the retargeted CMU twist reaches +-175 degrees.
    "WristLeft": ((-170, 170), (-180, 180), (-170, 170)),
    "WristRight": ((-170, 170), (-180, 180), (-170, 170)),
    "HandLeft": ((-120, 120), (-90, 90), (-120, 120)),
    "HandRight": ((-120, 120), (-90, 90), (-120, 120)),
    "HipLeft": ((-10, 10), (-10, 10), (-10, 10)),
    "HipRight": ((-10, 10), (-10, 10), (-10, 10)),
    # Hip joint (the thigh): x > 0 swings the knee forward; z > 0 turns the left leg
    # outwards and the right leg inwards.
    "KneeLeft": ((-60, 150), (-70, 70), (-45, 90)),
    "KneeRight": ((-60, 150), (-70, 70), (-90, 45)),
    # Knee (the shin): x < 0 bends it; little twist or sideways play.
    "AnkleLeft": ((-170, 10), (-30, 30), (-20, 20)),
    "AnkleRight": ((-170, 10), (-30, 30), (-20, 20)),
    # The ankle; the twist is left free: some retargeted CMU clips turn the foot bone about
    # itself by up to 173 degrees (a near-pi rotation vector flips sign).
    "FootLeft": ((-70, 70), (-180, 180), (-60, 90)),
    "FootRight": ((-70, 70), (-180, 180), (-90, 60)),
}


def _limits_array() -> np.ndarray:
    limits = np.zeros((N_JOINTS, 3, 2))
    limits[0] = [[-np.pi, np.pi]] * 3  # the root is free
    for name, box in JOINT_LIMITS_DEG.items():
        limits[JOINT_INDEX[name]] = np.radians(np.asarray(box, dtype=np.float64))
    return limits


@dataclass(frozen=True)
class BodyModel:
    """A skinned 20-joint body (paper Sect. 2): rest mesh, weights, chain, limits.

    Attributes
    ----------
    name : str
        The mesh (one of :data:`ACTOR_MESHES`), with a scale suffix if scaled.
    rest_vertices : (n, 3) float64
        Mesh vertices in the rest pose (metres, model frame).
    triangles : (m, 3) int32
    weights : (n, 20) float32
        Linear-blend-skinning weights per joint; rows sum to 1.
    rest_joints : (20, 3) float64
    correspondence_vertices : (k,) int64
        The predefined vertex subset C (paper Sect. 3.1): every joint's segment gets some.
    """

    name: str
    rest_vertices: np.ndarray
    triangles: np.ndarray
    weights: np.ndarray
    rest_joints: np.ndarray
    correspondence_vertices: np.ndarray
    frames: np.ndarray = field(repr=False)
    limits: np.ndarray = field(repr=False)

    @property
    def n_vertices(self) -> int:
        return len(self.rest_vertices)

    @property
    def stature(self) -> float:
        """Height at rest, sole to the top of the head (metres)."""
        return float(np.ptp(self.rest_vertices[:, 1]))

    @property
    def segment(self) -> np.ndarray:
        """(n,) the joint whose weight dominates each vertex."""
        return np.argmax(self.weights, axis=1)

    def joint_positions(self, root_position: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        """(..., 20, 3) joint positions of a pose (see :mod:`depthpose.kinematics`)."""
        return forward_kinematics(self.rest_joints, root_position, rotations)[0]

    def kinect_joints(self, root_position: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        """(..., 20, 3) the joints of a pose where the Kinect SDK places them
        (:mod:`depthpose.body.kinect`): what depthpose outputs and simulates as ground truth."""
        positions, glob = forward_kinematics(self.rest_joints, root_position, rotations)
        return kinect_joints(positions, glob, stature_m=self.stature)

    def orientations(
        self, root_position: np.ndarray, rotations: np.ndarray, *, global_rotations: np.ndarray | None = None
    ) -> Orientations:
        """The joint orientations of one pose, with this body's bone lengths and the offsets of
        the Kinect SDK's joints (:mod:`depthpose.orientations`): their forward kinematics gives
        :meth:`kinect_joints`.  ``global_rotations`` (20, 3, 3): the pose's, if already known
        (forward kinematics of this body), else computed."""
        glob = global_rotations
        if glob is None:
            _, glob = forward_kinematics(self.rest_joints, root_position, rotations)
        lengths = np.linalg.norm(self.rest_joints - self.rest_joints[np.maximum(PARENTS, 0)], axis=1)
        offsets = KINECT_OFFSETS_M * (self.stature / REFERENCE_STATURE_M)
        return Orientations.from_global_rotations(root_position, glob, self.frames, lengths, offsets)

    def skinning_transforms(
        self, root_position: np.ndarray, rotations: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint positions and the per-joint affine maps ``v -> A[j] v + b[j]`` of LBS."""
        positions, glob = forward_kinematics(self.rest_joints, root_position, rotations)
        pivot_rest = self.rest_joints[np.maximum(PARENTS, 0)]
        pivot = positions[..., np.maximum(PARENTS, 0), :]
        pivot_rest = np.where((PARENTS < 0)[:, None], self.rest_joints, pivot_rest)
        pivot = np.where((PARENTS < 0)[:, None], positions, pivot)
        b = pivot - np.einsum("...jab,jb->...ja", glob, pivot_rest)
        return positions, glob, b

    def skin(self, root_position: np.ndarray, rotations: np.ndarray, vertices: np.ndarray | None = None) -> np.ndarray:
        """Linear blend skinning: (n, 3) posed vertices (or of the given vertex subset).

        Each joint's segment turns about its parent joint:
        ``v' = sum_j w_j (G_j (v - q_j) + q'_j)`` with ``q`` the pivot at rest and ``q'`` posed.
        """
        _, glob, b = self.skinning_transforms(root_position, rotations)
        idx = slice(None) if vertices is None else vertices
        w = self.weights[idx].astype(np.float64)
        blended = w @ np.concatenate([glob.reshape(N_JOINTS, 9), b], axis=1)  # (n, 12)
        rest = self.rest_vertices[idx]
        return np.einsum("nab,nb->na", blended[:, :9].reshape(-1, 3, 3), rest) + blended[:, 9:]

    def local_rotvecs(self, rotations: np.ndarray) -> np.ndarray:
        """(..., 20, 3) rotation vectors of the local rotations in the joint frames."""
        local = np.einsum("jba,...jbc,jcd->...jad", self.frames, rotations, self.frames)
        return matrix_to_rotvec(local)

    def scaled(
        self, bone_scales: float | dict[str, float] | np.ndarray = 1.0, *, height_m: float | None = None
    ) -> BodyModel:
        """An actor of other proportions: each bone (and the flesh it carries) scaled.

        ``bone_scales`` is one factor for the whole body, a mapping joint name -> factor
        for the bone that ends at that joint (``HipCenter`` scales the pelvis), or a (20,)
        array.  Unnamed bones keep scale 1.  Vertices follow their joints by the skinning
        weights, each segment scaled about its pivot joint.  With ``height_m`` the result is
        then scaled as a whole (about the root joint) to that :attr:`stature`, metres.
        """
        scales = _bone_scale_array(bone_scales)
        if height_m is not None and not (np.isfinite(height_m) and height_m > 0):
            raise ValueError(f"`height_m` must be a positive height in metres, got {height_m!r}")
        new_joints, vertices = scaled_rest(self.rest_joints, self.rest_vertices, self.weights, scales)
        label = "x".join(f"{s:g}" for s in np.unique(scales))
        if height_m is not None:
            factor = height_m / np.ptp(vertices[:, 1])
            vertices = new_joints[0] + factor * (vertices - new_joints[0])
            new_joints = new_joints[0] + factor * (new_joints - new_joints[0])
            label = f"{height_m:.2f}m" if np.all(scales == 1.0) else f"{label},{height_m:.2f}m"
        return replace(
            self,
            name=f"{self.name}@{label}",
            rest_vertices=vertices,
            rest_joints=new_joints,
            frames=joint_frames(new_joints),
        )


def scaled_joints(rest_joints: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """(20, 3) rest joints with bone ``c`` (parent -> c) scaled by ``scales[c]``."""
    rest_joints = np.asarray(rest_joints, dtype=np.float64)
    joints = rest_joints.copy()
    for c in range(1, N_JOINTS):
        p = PARENTS[c]
        joints[c] = joints[p] + scales[c] * (rest_joints[c] - rest_joints[p])
    return joints


def scaled_rest(
    rest_joints: np.ndarray,
    rest_vertices: np.ndarray,
    weights: np.ndarray,
    scales: np.ndarray,
    *,
    lengths_only: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Rest joints and vertices with every bone scaled (the geometry of :meth:`BodyModel.scaled`).

    Bone ``c`` (parent -> c) is scaled by ``scales[c]``; each vertex follows its joints by
    the skinning weights, every segment scaled about its pivot (the parent joint; the
    root's about itself): ``v' = sum_j w_j (q'_j + S_j (v - q_j))``, where ``S_j`` scales by
    ``s_j`` in every direction, or, with ``lengths_only``, along the bone only (the limb
    longer, not thicker; the root's segment keeps its size).

    Parameters
    ----------
    rest_joints : (20, 3) float
    rest_vertices : (n, 3) float
    weights : (n, 20) float
        Skinning weights of ``rest_vertices`` (rows sum to 1).
    scales : (20,) float
    lengths_only : bool

    Returns
    -------
    joints : (20, 3) float64
    vertices : (n, 3) float64
    """
    rest_joints = np.asarray(rest_joints, dtype=np.float64)
    rest_vertices = np.asarray(rest_vertices, dtype=np.float64)
    scales = np.asarray(scales, dtype=np.float64)
    joints = scaled_joints(rest_joints, scales)
    pivot = np.maximum(PARENTS, 0)
    pivots_old = np.where((PARENTS < 0)[:, None], rest_joints, rest_joints[pivot])
    pivots_new = np.where((PARENTS < 0)[:, None], joints, joints[pivot])
    w = np.asarray(weights, dtype=np.float64)
    if not lengths_only:
        ws = w * scales
        return joints, rest_vertices * ws.sum(axis=1, keepdims=True) - ws @ pivots_old + w @ pivots_new
    bones = rest_joints - pivots_old
    lengths = np.linalg.norm(bones, axis=1, keepdims=True)
    axes = np.divide(bones, lengths, out=np.zeros_like(bones), where=lengths > 0)  # (20, 3), root 0
    # v' = v + sum_j w_j (q'_j - q_j) + sum_j w_j (s_j - 1) ((v - q_j) . a_j) a_j
    along = rest_vertices @ axes.T - np.sum(pivots_old * axes, axis=1)  # (n, 20)
    return joints, rest_vertices + w @ (pivots_new - pivots_old) + (w * (scales - 1.0) * along) @ axes


def _bone_scale_array(bone_scales) -> np.ndarray:
    if isinstance(bone_scales, dict):
        scales = np.ones(N_JOINTS)
        for name, value in bone_scales.items():
            if name not in JOINT_INDEX:
                raise ValueError(f"unknown joint {name!r} in `bone_scales`")
            scales[JOINT_INDEX[name]] = value
    else:
        scales = np.broadcast_to(np.asarray(bone_scales, dtype=np.float64), (N_JOINTS,)).copy()
    if not np.all(np.isfinite(scales)) or np.any(scales <= 0):
        raise ValueError(f"`bone_scales` must be positive and finite, got {scales}")
    return scales


def _reduce_weights(base_weights: dict[str, tuple[np.ndarray, np.ndarray]], n_base: int) -> np.ndarray:
    """(n_base, 20) weights of the base mesh on our joints (rig bones merged per joint)."""
    out = np.zeros((n_base, N_JOINTS))
    for bone, (idx, w) in base_weights.items():
        if bone not in RIG_BONE_TO_JOINT:
            raise makehuman.AssetError(f"weights for bone {bone!r}, which the cmu_mb rig does not have")
        np.add.at(out[:, JOINT_INDEX[RIG_BONE_TO_JOINT[bone]]], idx, w)
    return out


def _normalise_rows(weights: np.ndarray) -> np.ndarray:
    total = weights.sum(axis=1, keepdims=True)
    if np.any(total <= 0):
        raise makehuman.AssetError(f"{int(np.sum(total <= 0))} mesh vertices carry no skinning weight")
    return weights / total


def correspondence_subset(
    vertices: np.ndarray, segment: np.ndarray, *, size: int = 450, min_per_joint: int = 3
) -> np.ndarray:
    """The vertex subset C (paper Sect. 3.1), spread evenly over the body's surface.

    Farthest-point sampling over all vertices gives ``size`` vertices about evenly apart in
    space (the MakeHuman proxies crowd vertices on the hands and face: sampling by vertex
    count would give the fingers, which a depth camera barely resolves, a third of C);
    then every joint's segment is topped up to ``min_per_joint`` by farthest-point
    sampling within it, so every body part gets some.
    """

    def farthest(points: np.ndarray, k: int, chosen: list[int]) -> list[int]:
        if not chosen:
            centre = points.mean(axis=0)
            chosen = [int(np.argmin(np.linalg.norm(points - centre, axis=1)))]
        dist = np.min(np.linalg.norm(points[:, None, :] - points[chosen][None], axis=2), axis=1)
        while len(chosen) < k:
            nxt = int(np.argmax(dist))
            chosen.append(nxt)
            dist = np.minimum(dist, np.linalg.norm(points - points[nxt], axis=1))
        return chosen

    chosen = set(farthest(vertices, min(size, len(vertices)), []))
    for j in range(N_JOINTS):
        members = np.flatnonzero(segment == j)
        have = [int(np.flatnonzero(members == c)[0]) for c in chosen if segment[c] == j]
        need = min(min_per_joint, len(members))
        if len(have) < need:
            chosen.update(members[farthest(vertices[members], need, have)].tolist())
    return np.array(sorted(chosen), dtype=np.int64)


def _transfer_to_unbound_mesh(
    mesh: makehuman.ObjMesh,
    donor_obj: makehuman.ObjMesh,
    donor_fitted: np.ndarray,
    donor_weights: np.ndarray,
    k: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """Fit a proxy that ships without a ``.proxy`` binding (``female1605``) through a donor.

    The donor (``male1591``) is known both as its ``.obj`` and fitted to the base mesh.
    Each vertex takes the inverse-distance mean of its ``k`` nearest donor vertices'
    fitting displacement and skinning weights (both proxies share MakeHuman's topology
    conventions and rest shape closely, so near neighbours are the same body part).
    """
    from scipy.spatial import cKDTree

    dist, idx = cKDTree(donor_obj.vertices).query(mesh.vertices, k=k)
    w = 1.0 / np.maximum(dist, 1e-6)
    w /= w.sum(axis=1, keepdims=True)
    shift = donor_fitted - donor_obj.vertices
    vertices = mesh.vertices + np.einsum("nk,nkd->nd", w, shift[idx])
    weights = np.einsum("nk,nkj->nj", w, donor_weights[idx])
    return vertices, weights


def _fit_proxy(
    data: Path, name: str, base: makehuman.ObjMesh, base_weights: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rest vertices, triangles and reduced weights of proxy mesh ``name``."""
    mesh = makehuman.read_obj(data / f"{name}.obj")
    proxy_path = data / f"{name}.proxy"
    if proxy_path.is_file():
        binding = makehuman.read_proxy(proxy_path)
        if len(binding.refs) != len(mesh.vertices):
            raise makehuman.AssetError(
                f"{proxy_path}: binds {len(binding.refs)} vertices, {name}.obj has {len(mesh.vertices)}"
            )
        if binding.refs.max() >= len(base.vertices):
            raise makehuman.AssetError(f"{proxy_path}: refers to a vertex beyond base.obj")
        vertices = binding.fit(base.vertices)
        weights = np.einsum("nk,nkj->nj", binding.weights, base_weights[binding.refs])
        return vertices, mesh.triangles, weights
    donor_obj = makehuman.read_obj(data / "male1591.obj")
    donor_vertices, _, donor_weights = _fit_proxy(data, "male1591", base, base_weights)
    vertices, weights = _transfer_to_unbound_mesh(mesh, donor_obj, donor_vertices, donor_weights)
    return vertices, mesh.triangles, weights


def _base_skin(base: makehuman.ObjMesh, base_weights: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rest vertices, triangles and reduced weights of the base mesh's skin.

    The skin is the ``body`` face group: the ``helper-*`` groups (tights, skirt, hair, eyes,
    teeth, ...) and the ``joint-*`` cubes are left out, with the vertices only they use.
    """
    if "body" not in base.group_triangles:
        raise makehuman.AssetError("base.obj has no 'body' face group")
    used, triangles = np.unique(base.triangles[base.group_triangles["body"]], return_inverse=True)
    return base.vertices[used], triangles.reshape(-1, 3), base_weights[used]


#: Files the body model is built from (relative to the data directory).
BODY_INPUTS: tuple[str, ...] = ("makehuman/base.obj", "makehuman/rig.cmu_mb.json", "makehuman/weights.cmu_mb.json")
_CACHE_FORMAT = 1


def _inputs_digest(data: Path, mesh: str) -> str:
    """A digest of the input files' contents and this module's build code version."""
    names = list(BODY_INPUTS)
    if mesh in MESHES:
        names += [f"makehuman/{mesh}.obj", f"makehuman/{mesh}.proxy"]
    if mesh not in ("male1591", "base"):  # fitted through the male1591 donor if unbound
        names += ["makehuman/male1591.obj", "makehuman/male1591.proxy"]
    h = hashlib.sha1(f"body-cache-{_CACHE_FORMAT}".encode())
    h.update(Path(__file__).read_bytes())
    h.update(Path(makehuman.__file__).read_bytes())
    for rel in names:
        path = data / rel
        h.update(rel.encode())
        if path.is_file():
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _check_mesh(mesh: str) -> None:
    if mesh not in ACTOR_MESHES:
        raise ValueError(f"unknown mesh {mesh!r}; choose one of {', '.join(ACTOR_MESHES)}")


def build_body_model(data: Path, mesh: str = "male1591") -> BodyModel:
    """Build the body model from the MakeHuman assets in ``data/makehuman`` (no cache)."""
    _check_mesh(mesh)
    mh = Path(data) / "makehuman"
    base = makehuman.read_obj(mh / "base.obj")
    rig = makehuman.read_rig(mh / "rig.cmu_mb.json", base)
    base_weights = _reduce_weights(
        makehuman.read_weights(mh / "weights.cmu_mb.json", len(base.vertices)), len(base.vertices)
    )
    if mesh == "base":
        vertices, triangles, weights = _base_skin(base, base_weights)
    else:
        vertices, triangles, weights = _fit_proxy(mh, mesh, base, base_weights)
    weights = _normalise_rows(weights)
    rest_joints = _rig_joint_positions(rig)
    return BodyModel(
        name=mesh,
        rest_vertices=vertices,
        triangles=np.ascontiguousarray(triangles, dtype=np.int32),
        weights=weights.astype(np.float32),
        rest_joints=rest_joints,
        correspondence_vertices=correspondence_subset(vertices, np.argmax(weights, axis=1)),
        frames=joint_frames(rest_joints),
        limits=_limits_array(),
    )


def load_body_model(data_dir: str | Path | None = None, mesh: str = "male1591") -> BodyModel:
    """The body model for ``mesh`` (one of :data:`ACTOR_MESHES`), built once and cached
    (rebuilt when an input changes)."""
    _check_mesh(mesh)
    data = resolve_data_dir(data_dir)
    if not (data / "makehuman").is_dir():
        raise FileNotFoundError(
            f"no MakeHuman assets in {data / 'makehuman'}; run `depthpose data check` "
            "(and `depthpose data fetch`) or pass --data DIR"
        )
    cache = cache_dir() / "body" / f"{mesh}-{_inputs_digest(data, mesh)}.npz"
    if cache.is_file():
        try:
            with np.load(cache, allow_pickle=False) as z:
                rest_joints = z["rest_joints"]
                return BodyModel(
                    name=mesh,
                    rest_vertices=z["rest_vertices"],
                    triangles=z["triangles"],
                    weights=z["weights"],
                    rest_joints=rest_joints,
                    correspondence_vertices=z["correspondence_vertices"],
                    frames=joint_frames(rest_joints),
                    limits=_limits_array(),
                )
        except (OSError, KeyError, ValueError) as exc:
            log.warning("body model cache %s unreadable (%s); rebuilding", cache, exc)
    model = build_body_model(data, mesh)
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache.with_suffix(".tmp.npz")
    np.savez(
        tmp,
        rest_vertices=model.rest_vertices,
        triangles=model.triangles,
        weights=model.weights,
        rest_joints=model.rest_joints,
        correspondence_vertices=model.correspondence_vertices,
    )
    tmp.replace(cache)
    return model
