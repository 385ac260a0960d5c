"""Late fusion per arm: the winner's, the other hypothesis', one hanging or one reaching for an extremum.

The vote (paper Sect. 3.4) picks a whole body.  On real people an arm often hangs against
the torso: no geodesic extremum marks its hand, so the database pose places that arm
wherever another extremum suggests, and the local optimisation, starting from an arm bent
onto the chest, finds the chest surface there and keeps it (Kinect v1 frames of UTD-MHAD:
with the whole-body vote's choice the arms' joints lie 188 mm from the Kinect SDK's on
average; choosing each arm from the two hypotheses would give 173 mm; adding an arm hanging
at the side as a third option, 126 mm).  So after the vote each arm is chosen again, among
the winner's, the other hypothesis' and a hanging arm (:func:`hanging_arm`), by how well
that arm alone explains the frame (:meth:`ArmChooser.scores`); the rest of the body stays the
winner's.

An arm folded onto the chest explains the chest's surface as well as the hanging arm
explains the arm's: the depth alone does not tell them apart, and a template arm that hangs a
little off the real one scores worse.  What does is volume: a forearm laid across the chest
lies inside the torso's, where no real forearm can be.  So the score also counts how deep the
arm's forearm and hand lie inside a capsule about the spine as thick as the chest
(:data:`ARM_TORSO_RADIUS_M`, weight ``torso_weight``).

An arm pointing at the camera (a punch, a push, a catch) is the opposite case: its hand is a
geodesic extremum in front of the chest, but neither hypothesis may have an arm there (the
database's labelling put that extremum elsewhere; the local fit cannot swing a hanging arm up
by 90 degrees in a few iterations).  So each arm also gets candidates reaching for the
extrema within its reach (:func:`reaching_arm`, two-bone inverse kinematics), at most
:data:`REACH_CANDIDATES` of them.  UTD-MHAD trial 1 (54 sequences), hybrid, mean raw distance
to the Kinect SDK's joints / hands and wrists (mm): 81.5 / 161.0 without them; reaching for
the first 5 extrema 80.2 / 158.6, the first 10 78.3 / 149.0, all 20 77.9 / 147.9 (at most 6
candidates: 78.2 / 150.4).  ``bench accuracy --quick``, hybrid: 78 -> 70 mm.  Not kept: no
reaching for an arm whose hand is at an extremum already (78.3 / 144.2 against 76.3 / 135.9
after the local fit's orthonormality fix; ~12 % faster), and no reaching for the extremum
at the other arm's hand (76.4 / 135.3: no gain).  They cost: the vote and arm choice took
21-23 ms per frame instead of 9-10 ms on UTD-MHAD today (this machine ~2.7x slower than on
2026-12-17).

Each arm is scored with the rest of the body held, the other arm included, so an arm laid
onto the other (both hands on one extremum) explains the depth as well as the arm hanging at
the side, whose points the torso covers already.  Two arms cannot fill the same space: the
score also counts how deep the forearm and hand lie inside the other arm's
(:func:`arm_clash`, weight ``clash_weight``; the measurements at :data:`ARM_CLASH_WEIGHT`).
"""

from __future__ import annotations

import copy
import math

import numpy as np

from depthpose._jit import njit
from depthpose.body import BodyModel
from depthpose.geometry import rotvec_to_matrix
from depthpose.skeleton import JOINT_INDEX, N_JOINTS
from depthpose.tracker._localopt_kernels import (
    _in_front_depth,
    _nearest_points,
    _penetration_depth,
    _posed_subset,
    _rotvec_to_matrix,
    _unoccluded,
)
from depthpose.tracker.localopt import CloudIndex, LocalOptimiser, Pose, capsule_penetration
from depthpose.tracker.silhouette import Silhouette, _outside_m, nearest_surface
from depthpose.tracker.voting import _nearest_distances, nearest_distances

#: The joints whose rotations make an arm (the bones shoulder -> elbow -> wrist -> hand).
ARM_JOINTS: dict[str, tuple[int, ...]] = {
    side: tuple(JOINT_INDEX[f"{part}{side}"] for part in ("Elbow", "Wrist", "Hand")) for side in ("Left", "Right")
}
#: A hanging arm: the upper arm this far out from vertical, the forearm bent forward by this.
HANGING_OUT_DEG = 8.0
HANGING_BEND_DEG = 15.0
#: Distances in the arm's score count up to this (metres).
ARM_TRUNCATE_M = 0.10
#: Cloud points sampled for the score's cloud -> model term.
ARM_CLOUD_SAMPLES = 300
#: A cloud point farther than this from every C vertex but the arm's is the arm's to explain.
ARM_OWN_POINT_M = 0.05
#: A C vertex counts as in front of the measured surface beyond this (metres) ...
ARM_FREE_SPACE_MARGIN_M = 0.03
#: ... of the nearest surface measured within this many pixels of its own
#: (:func:`~depthpose.tracker.silhouette.nearest_surface`): a forearm held in front of the
#: chest 2 px off the real one would otherwise count its edge as floating before the chest,
#: and lose to an arm wrongly laid on the chest.  UTD-MHAD trial 1, hybrid, raw / hands and
#: wrists (mm): at its pixel 75.5 / 132.5, within 2 px 74.7 / 129.5 (raised hands 184 ->
#: 165 and 168 -> 162); quick simulated suite 60.2 -> 57.2 mm.
ARM_FREE_SPACE_WINDOW_PX = 2
#: The torso of the score's volume term: a capsule of this radius about the spine (metres),
#: the chest's half depth and a forearm's half thickness; larger than the local fit's
#: ``LocalOptParams.torso_radius_m`` (0.10), which must let a hand rest on the belly.
#: UTD-MHAD trial 1 (54 sequences), hybrid, hands and wrists (raw, mm) at torso weight 1:
#: radius 0.14 -> 190, 0.16 -> 179, 0.19 -> 170, 0.22 -> 167; at radius 0.19, weight
#: 1 -> 170, 2 -> 161, 4 -> 165; without the term 192.
ARM_TORSO_RADIUS_M = 0.19
#: The volume term's weight (the measurements above).
ARM_TORSO_WEIGHT = 2.0
#: The other arm's forearm and hand, for the score's clash term: capsules of this radius about
#: its bones elbow -> wrist -> hand (metres, a forearm's thickness less a hand resting on it).
ARM_CLASH_RADIUS_M = 0.04
#: The clash term's weight (0: off).  UTD-MHAD trial 1 (54 sequences), hybrid, raw / hands
#: and wrists (mm): without the term 76.7 / 136.0; weight 2 -> 76.4 / 134.8, 5 -> 76.0 /
#: 133.4, 10 -> 76.2 / 133.3; radius 0.06 at weight 5 -> 76.6 / 134.5.  It mends an arm laid
#: onto the drawing arm (draw x, subject 2: 101 -> 73 mm) and costs crossed arms (arm cross,
#: subject 1: 71 -> 83 mm), whose forearms touch.
ARM_CLASH_WEIGHT = 5.0
#: Reaching arms: at most this many per arm and frame (by default), for extrema within this factor of the
#: arm's length from its shoulder, farther than ``REACH_OTHER_END_M`` from the head and the
#: feet and than ``REACH_SAME_HAND_M`` from the arm's hand (the arm is there already).
REACH_CANDIDATES = 3
REACH_MARGIN = 1.1
REACH_OTHER_END_M = 0.25
REACH_SAME_HAND_M = 0.10
#: A reaching arm's elbow bends down, and out by this much (relative to down).
REACH_ELBOW_OUT = 0.5


def hanging_arm(body: BodyModel, side: str) -> np.ndarray:
    """(3, 3, 3) local rotations of the elbow, wrist and hand joints that let the arm hang at
    the body's side in the rest frame: the upper arm turned about the forward axis to
    :data:`HANGING_OUT_DEG` from vertical, the forearm turned in line with it and bent
    forward by :data:`HANGING_BEND_DEG`, the hand as at rest."""
    j = body.rest_joints
    shoulder, elbow, wrist = (j[JOINT_INDEX[f"{p}{side}"]] for p in ("Shoulder", "Elbow", "Wrist"))
    upper = elbow - shoulder
    outward = math.copysign(1.0, upper[0])  # +X is the body's left
    angle_now = math.atan2(abs(upper[0]), -upper[1])  # from straight down, in the frontal plane
    turn = rotvec_to_matrix(np.array([0.0, 0.0, -outward * (angle_now - math.radians(HANGING_OUT_DEG))]))
    # The forearm: from its rest direction (in the upper arm's frame, turned with it) onto the
    # upper arm's new direction, then bent forward about the body's left-right axis.
    hanging_upper = turn @ upper
    forearm = turn @ (wrist - elbow)
    target = rotvec_to_matrix(np.array([-math.radians(HANGING_BEND_DEG), 0.0, 0.0])) @ hanging_upper
    align = _rotation_between(forearm, target)
    # Local rotations: the wrist joint's is in the elbow bone's frame (already turned).
    wrist_local = turn.T @ align @ turn
    return np.stack([turn, wrist_local, np.eye(3)])


def reaching_arm(pose: Pose, positions: np.ndarray, glob: np.ndarray, side: str, target: np.ndarray) -> Pose | None:
    """``pose`` with arm ``side`` reaching for ``target`` (a geodesic extremum, camera frame):
    two-bone inverse kinematics, the wrist on the line shoulder -> target, short of it by the
    hand's length, the hand along that line, the elbow bent down and out
    (:data:`REACH_ELBOW_OUT`); each bone turned from its direction in ``pose`` (joint
    ``positions``, global rotations ``glob``) by the smallest rotation, so it keeps its twist.
    None when the target lies on the line of the body's down direction through the shoulder
    (no bending plane)."""
    rotations = np.array(pose.rotations, dtype=np.float64)
    ok = _reach(
        rotations,
        np.ascontiguousarray(positions, dtype=np.float64),
        np.ascontiguousarray(glob, dtype=np.float64),
        _ARM_CHAIN[side],
        np.ascontiguousarray(target, dtype=np.float64),
    )
    return Pose(pose.root_position, rotations) if ok else None


#: Per side, the joints shoulder, elbow, wrist, hand and the shoulder centre (of the kernels).
_ARM_CHAIN = {
    side: np.array(
        [*(JOINT_INDEX[f"{p}{side}"] for p in ("Shoulder", "Elbow", "Wrist", "Hand")), JOINT_INDEX["ShoulderCenter"]]
    )
    for side in ("Left", "Right")
}
#: The joints no arm reaches for (:data:`REACH_OTHER_END_M`).
_OTHER_ENDS = np.array([JOINT_INDEX[n] for n in ("Head", "FootLeft", "FootRight")])


@njit(cache=True)
def _rotation_between(a, b):
    """The rotation turning direction ``a`` onto direction ``b`` (about their common normal):
    ``I + [v]x + [v]x^2 / (1 + c)`` with ``v = a x b``, ``c = a . b`` (unit vectors)."""
    na = np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    nb = np.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2])
    ax, ay, az, bx, by, bz = a[0] / na, a[1] / na, a[2] / na, b[0] / nb, b[1] / nb, b[2] / nb
    vx, vy, vz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    c = ax * bx + ay * by + az * bz
    s = np.sqrt(vx * vx + vy * vy + vz * vz)
    out = np.eye(3)
    if s < 1e-9:
        return out
    if c < -0.9:  # nearly opposite: 1 + c loses precision, the axis-angle form does not
        angle = np.arctan2(s, c)
        _rotvec_to_matrix(np.array([vx / s * angle, vy / s * angle, vz / s * angle]), out)
        return out
    k = 1.0 / (1.0 + c)
    out[0, 0], out[0, 1], out[0, 2] = 1.0 - k * (vy * vy + vz * vz), k * vx * vy - vz, k * vx * vz + vy
    out[1, 0], out[1, 1], out[1, 2] = k * vx * vy + vz, 1.0 - k * (vx * vx + vz * vz), k * vy * vz - vx
    out[2, 0], out[2, 1], out[2, 2] = k * vx * vz - vy, k * vy * vz + vx, 1.0 - k * (vx * vx + vy * vy)
    return out


@njit(cache=True)
def _reach(rotations, positions, glob, chain, target):
    """:func:`reaching_arm` in place on ``rotations`` (the pose's, copied): False (and
    ``rotations`` untouched) when there is no bending plane.  ``chain`` as :data:`_ARM_CHAIN`."""
    i_shoulder, i_elbow, i_wrist, i_hand = chain[0], chain[1], chain[2], chain[3]
    shoulder, elbow, wrist, hand = positions[i_shoulder], positions[i_elbow], positions[i_wrist], positions[i_hand]
    upper_len = np.linalg.norm(elbow - shoulder)
    fore_len = np.linalg.norm(wrist - elbow)
    toward = target - shoulder
    distance = np.linalg.norm(toward)
    if distance < 1e-6:
        return False
    along = toward / distance
    shortest, longest = abs(upper_len - fore_len) + 1e-3, upper_len + fore_len - 1e-3
    distance = min(max(distance - np.linalg.norm(hand - wrist), shortest), longest)
    outward = shoulder - positions[chain[4]]
    bend = -glob[0][:, 1] + REACH_ELBOW_OUT * outward / max(np.linalg.norm(outward), 1e-9)
    bend -= (bend @ along) * along
    if np.linalg.norm(bend) < 1e-6:
        return False
    bend /= np.linalg.norm(bend)
    cos_angle = (upper_len**2 + distance**2 - fore_len**2) / (2.0 * upper_len * distance)
    angle = np.arccos(min(max(cos_angle, -1.0), 1.0))
    new_elbow = shoulder + upper_len * (np.cos(angle) * along + np.sin(angle) * bend)
    new_wrist = shoulder + distance * along
    wrist_rotation, hand_rotation = rotations[i_wrist].copy(), rotations[i_hand].copy()
    # Bone by bone: the global rotation of the bone ending at joint j turns its vector (glob[j]).
    turn_upper = _rotation_between(elbow - shoulder, new_elbow - shoulder)
    glob_upper = turn_upper @ glob[i_elbow]
    rotations[i_elbow] = glob[i_shoulder].T @ glob_upper
    turn_fore = _rotation_between(turn_upper @ (wrist - elbow), new_wrist - new_elbow)
    glob_fore = turn_fore @ glob_upper @ wrist_rotation
    rotations[i_wrist] = glob_upper.T @ glob_fore
    turn_hand = _rotation_between(turn_fore @ turn_upper @ (hand - wrist), along)
    rotations[i_hand] = glob_fore.T @ turn_hand @ glob_fore @ hand_rotation
    return True


@njit(cache=True)
def _reaching(rotations, positions, glob, chain, ends, extrema, limit):
    """The rotations of up to ``limit`` reaching arms (:meth:`ArmChooser.reaching`), as
    (count, (limit, 20, 3, 3) rotations)."""
    out = np.empty((limit, rotations.shape[0], 3, 3))
    shoulder = positions[chain[0]]
    reach = 0.0
    for b in range(3):
        reach += np.linalg.norm(positions[chain[b + 1]] - positions[chain[b]])
    reach *= REACH_MARGIN
    hand = positions[chain[3]]
    n = 0
    for e in range(extrema.shape[0]):
        if n == limit:
            break
        target = extrema[e]
        if np.linalg.norm(target - shoulder) > reach or np.linalg.norm(target - hand) < REACH_SAME_HAND_M:
            continue
        near_end = False
        for k in range(ends.shape[0]):
            if np.linalg.norm(positions[ends[k]] - target) < REACH_OTHER_END_M:
                near_end = True
        if near_end:
            continue
        out[n] = rotations
        if _reach(out[n], positions, glob, chain, target):
            n += 1
    return n, out


class ArmChooser:
    """Chooses each arm of a pose among alternatives (module docstring).

    Parameters
    ----------
    optimiser : LocalOptimiser
        Of the tracking model (its subset C and skinning).
    torso_weight : float
        Of the score's volume term (module docstring; 0: off).
    reach_candidates : int
        Reaching arms per arm and frame, at most (:meth:`reaching`; 0: none).
    clash_weight : float
        Of the score's clash term (:func:`arm_clash`; 0: off).
    """

    def __init__(
        self,
        optimiser: LocalOptimiser,
        torso_weight: float = ARM_TORSO_WEIGHT,
        reach_candidates: int = REACH_CANDIDATES,
        clash_weight: float = ARM_CLASH_WEIGHT,
    ) -> None:
        for name, weight in (("torso_weight", torso_weight), ("clash_weight", clash_weight)):
            if not (math.isfinite(weight) and weight >= 0):
                raise ValueError(f"`{name}` must be a finite number >= 0, got {weight!r}")
        if isinstance(reach_candidates, bool) or not isinstance(reach_candidates, int) or reach_candidates < 0:
            raise ValueError(f"`reach_candidates` must be an integer >= 0, got {reach_candidates!r}")
        self.optimiser = optimiser
        self.torso_weight = float(torso_weight)
        self.reach_candidates = reach_candidates
        self.clash_weight = float(clash_weight)
        segment = optimiser.body.segment[optimiser.subset]
        self._rows = {side: np.flatnonzero(np.isin(segment, joints)) for side, joints in ARM_JOINTS.items()}
        # The forearm and the hand: the segments of the wrist and hand joints.
        self._forearm_rows = {side: np.flatnonzero(np.isin(segment, joints[1:])) for side, joints in ARM_JOINTS.items()}
        self._others = {side: np.flatnonzero(~np.isin(segment, joints)) for side, joints in ARM_JOINTS.items()}
        self._is_arm = {side: np.isin(segment, joints) for side, joints in ARM_JOINTS.items()}
        self._hanging = {side: hanging_arm(optimiser.body, side) for side in ARM_JOINTS}

    def reshaped(self, optimiser: LocalOptimiser) -> ArmChooser:
        """This chooser for ``optimiser``, a :meth:`LocalOptimiser.reshaped` of its own (the
        same subset C in another shape): only the hanging arms change."""
        out = copy.copy(self)
        out.optimiser = optimiser
        out._hanging = {side: hanging_arm(optimiser.body, side) for side in ARM_JOINTS}
        return out

    def choose(
        self,
        winner: Pose,
        others: list[Pose],
        index: CloudIndex,
        depth_m: np.ndarray,
        silhouette: Silhouette,
        extrema: np.ndarray | None = None,
    ) -> Pose:
        """``winner`` with each arm replaced by the best-scoring of its own, the ``others``',
        the hanging arm and arms reaching for the geodesic ``extrema`` ((n, 3), camera frame;
        :meth:`reaching`), by :meth:`scores`.  ``index`` and ``depth_m`` are in the
        silhouette's camera."""
        cloud = index.cloud[:: max(1, len(index.cloud) // ARM_CLOUD_SAMPLES)]
        surface_m = nearest_surface(depth_m, ARM_FREE_SPACE_WINDOW_PX)
        pose = winner
        for side, joints in ARM_JOINTS.items():
            chosen = list(joints)
            options = [pose.rotations[chosen]] + [o.rotations[chosen] for o in others] + [self._hanging[side]]
            candidates: list[np.ndarray] = []
            for arm in options:
                if candidates and any(_same_arm(arm, c[chosen]) for c in candidates):
                    continue  # the same arm (the hypotheses agree)
                rotations = np.array(pose.rotations, dtype=np.float64)
                rotations[chosen] = arm
                candidates.append(rotations)
            x, _, positions, glob = self.optimiser.subset_vertices(pose)
            if extrema is not None and self.reach_candidates:
                candidates += [c.rotations for c in self.reaching(pose, positions, glob, side, extrema)]
            if len(candidates) == 1:
                continue
            # The cloud points the rest of the body leaves unexplained are the arm's to explain.
            samples = np.ascontiguousarray(cloud[nearest_distances(cloud, x[self._others[side]]) > ARM_OWN_POINT_M])
            scores = self.scores(
                Pose(pose.root_position, np.stack(candidates)), side, index, depth_m, silhouette, samples, surface_m
            )
            pose = Pose(pose.root_position, candidates[int(np.argmin(scores))])
        return pose

    def reaching(
        self, pose: Pose, positions: np.ndarray, glob: np.ndarray, side: str, extrema: np.ndarray
    ) -> list[Pose]:
        """Up to ``reach_candidates`` poses with arm ``side`` of ``pose`` (its joint
        ``positions`` and global rotations ``glob``) reaching for one of the ``extrema`` (in
        their order) within its reach and not at the head, a foot or the arm's own hand
        (:func:`reaching_arm`)."""
        if not self.reach_candidates or not len(extrema):
            return []
        count, rotations = _reaching(
            np.array(pose.rotations, dtype=np.float64),
            np.ascontiguousarray(positions, dtype=np.float64),
            np.ascontiguousarray(glob, dtype=np.float64),
            _ARM_CHAIN[side],
            _OTHER_ENDS,
            np.ascontiguousarray(extrema, dtype=np.float64),
            self.reach_candidates,
        )
        return [Pose(pose.root_position, r) for r in rotations[:count]]

    def scores(
        self,
        candidates: Pose,
        side: str,
        index: CloudIndex,
        depth_m: np.ndarray,
        silhouette: Silhouette,
        samples: np.ndarray,
        surface_m: np.ndarray,
    ) -> np.ndarray:
        """(c,) how badly arm ``side`` of each of the ``candidates`` (one root position, (c,
        20, 3, 3) rotations) explains the frame (metres, lower is better): the mean distance
        of its facing C vertices in view to the cloud, of its C vertices off the silhouette
        and in front of the nearest surface measured about their pixels (``surface_m``,
        :data:`ARM_FREE_SPACE_WINDOW_PX`), and of the cloud ``samples`` (those the rest of
        the body leaves unexplained) to the arm's nearest C vertex, each truncated at
        :data:`ARM_TRUNCATE_M`; plus ``torso_weight`` times the mean depth of its forearm and
        hand C vertices inside the torso (:data:`ARM_TORSO_RADIUS_M`) and ``clash_weight``
        times their mean depth inside the other arm's forearm and hand (:func:`arm_clash`)."""
        if index.intrinsics != silhouette.intrinsics:
            raise ValueError("the cloud's index and the silhouette must be in one camera")
        rotations = np.ascontiguousarray(candidates.rotations, dtype=np.float64)
        if rotations.ndim != 4 or rotations.shape[1:] != (N_JOINTS, 3, 3):
            raise ValueError(f"`candidates.rotations` must be (c, {N_JOINTS}, 3, 3), got {rotations.shape}")
        return _arm_scores(
            self.optimiser.skinning,
            np.array(candidates.root_position, dtype=np.float64),
            rotations,
            self._is_arm[side],
            self._rows[side],
            self._forearm_rows[side],
            _ARM_CHAIN[OTHER_SIDE[side]][1:4],
            index.arrays,
            (np.ascontiguousarray(depth_m, dtype=np.float32), silhouette.nearest, silhouette.frame, silhouette.camera),
            np.ascontiguousarray(samples, dtype=np.float64),
            np.ascontiguousarray(surface_m, dtype=np.float32),
            (self.torso_weight, self.clash_weight),
        )


def _same_arm(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two arms' rotations agree within 1e-3 (as ``np.allclose(a, b, atol=1e-3)``)."""
    return bool((np.abs(a - b) <= 1e-3 + 1e-5 * np.abs(b)).all())


#: The arm on the other side.
OTHER_SIDE = {"Left": "Right", "Right": "Left"}


def arm_clash(x: np.ndarray, positions: np.ndarray, rows: np.ndarray, side: str, radius_m: float) -> float:
    """Mean over ``rows`` of the points ``x`` of how deep each lies inside the forearm and hand
    of arm ``side``: capsules of ``radius_m`` about its bones elbow -> wrist -> hand of the
    joint ``positions`` (metres; 0 outside).  Two arms cannot fill the same space: an arm laid
    onto the other, both hands on one extremum, explains the depth as well as the arm where it
    is."""
    chain = positions[[JOINT_INDEX[f"{part}{side}"] for part in ("Elbow", "Wrist", "Hand")]]
    return capsule_penetration(x, chain, rows, radius_m)


@njit(cache=True)
def _arm_scores(
    skinning, root, candidates, is_arm, rows, forearm_rows, other_arm, index, frame, samples, surface, weights
):
    """:meth:`ArmChooser.scores` of each of the ``candidates`` (rotations).  ``frame`` is
    (depth, nearest, silhouette frame, camera) of the prepared depth image and its
    :class:`~depthpose.tracker.silhouette.Silhouette`; ``other_arm`` the other arm's elbow,
    wrist and hand joints; ``weights`` (torso, clash)."""
    parents, offsets, pivot_joint, pivot_rest, weight_joint, weight_value, n_weights, rest, rest_normals = skinning
    depth, nearest, silhouette_frame, camera = frame
    fx, fy, cx, cy = camera
    cut = silhouette_frame[4:]
    truncate = ARM_TRUNCATE_M
    arm = np.empty((rows.shape[0], 3))
    outside = np.empty(rows.shape[0])
    out = np.empty(candidates.shape[0])
    for c in range(candidates.shape[0]):
        positions, _, x, _, facing = _posed_subset(
            parents, offsets, pivot_joint, pivot_rest, weight_joint, weight_value, n_weights, rest, rest_normals,
            root, candidates[c],
        )  # fmt: skip
        own = np.empty(facing.shape[0], dtype=np.int64)
        n = 0
        for m in range(facing.shape[0]):
            if is_arm[facing[m]]:
                own[n] = facing[m]
                n += 1
        seen = _unoccluded(x, own[:n], depth, fx, fy, cx, cy, np.inf, cut)
        to_cloud = truncate
        if seen.shape[0]:
            distances = np.empty(seen.shape[0])
            _nearest_points(
                x, seen, index, truncate, distances, np.empty(seen.shape[0], dtype=np.int64),
                np.full(x.shape[0], -1, dtype=np.int64),
            )  # fmt: skip
            to_cloud = np.minimum(distances, truncate).mean()
        for m in range(rows.shape[0]):
            arm[m] = x[rows[m]]
        _outside_m(arm, nearest, silhouette_frame, fx, fy, cx, cy, outside)
        off = np.minimum(outside, truncate).mean()
        front = _in_front_depth(arm, surface, camera, ARM_FREE_SPACE_MARGIN_M, truncate)
        to_model = 0.0
        if samples.shape[0]:
            to_model = np.minimum(_nearest_distances(samples, arm), truncate).mean()
        inside = _penetration_depth(x, positions[:3], forearm_rows, ARM_TORSO_RADIUS_M)
        clash = _penetration_depth(x, positions[other_arm], forearm_rows, ARM_CLASH_RADIUS_M)
        out[c] = to_cloud + off + front + to_model + weights[0] * inside + weights[1] * clash
    return out
