"""The person's body shape from the first seconds of tracking (after Helten et al., 3DV 2013).

The paper's body model is fixed (Baak et al. 2011, Sect. 4: "input scaled to the model");
its authors' follow-up personalises the model to the person before tracking with the same
hybrid.  Here the person's bone lengths are estimated while tracking, with no calibration
pose: after each well-fitted frame, the fit's correspondence pairs at the final pose
(:meth:`~depthpose.tracker.localopt.LocalOptimiser.pairs`) say how the posed subset C would
have to move, and the derivative of C with respect to the bone scales (by finite
differences) says which scales move it so.  Each frame's normal equations are folded into a
running information-form estimate (recursive least squares with forgetting), pulled weakly
towards the model's own shape.  The scales are tied per group (left and right alike, the
hand with the forearm, the foot with the shin) so that every group is seen in most poses.

Frames are few and poses change, so pose and shape are estimated in turn: the pose by the
fit with the current shape, the shape with the pose held.  A shape applied every few frames
lets the pose fits settle to it before the next estimate.

References
----------
T. Helten, A. Baak, G. Bharaj, M. Mueller, H.-P. Seidel, C. Theobalt, "Personalization and
Evaluation of a Real-time Depth-based Full Body Tracker", 3DV 2013.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from depthpose.body import BodyModel
from depthpose.body.model import scaled_rest
from depthpose.skeleton import JOINT_INDEX, N_JOINTS
from depthpose.tracker.localopt import CloudIndex, LocalOptimiser, Pose
from depthpose.tracker.silhouette import Silhouette

#: The tied groups of bone scales: name, and the joints whose bones (parent -> joint) the
#: group scales.  HipCenter, the root, has no bone.
SHAPE_GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("torso", ("Spine", "ShoulderCenter", "Head")),
    ("width", ("ShoulderLeft", "ShoulderRight", "HipLeft", "HipRight")),
    ("arms", ("ElbowLeft", "ElbowRight", "WristLeft", "WristRight", "HandLeft", "HandRight")),
    ("legs", ("KneeLeft", "KneeRight", "AnkleLeft", "AnkleRight", "FootLeft", "FootRight")),
)
N_GROUPS = len(SHAPE_GROUPS)

#: Parts that a depth camera at a few metres sees a few pixels wide, and the contour removal
#: (paper Sect. 2) strips to a sliver: their pairs would pull the shape in.
THIN_PARTS = np.array([JOINT_INDEX[n] for n in ("HandLeft", "HandRight", "FootLeft", "FootRight")])

#: (20, G) 0/1: which group scales each joint's bone.
GROUP_OF_JOINT = np.zeros((N_JOINTS, N_GROUPS))
for _g, (_, _joints) in enumerate(SHAPE_GROUPS):
    for _name in _joints:
        GROUP_OF_JOINT[JOINT_INDEX[_name], _g] = 1.0


def joint_scales(group_scales: np.ndarray) -> np.ndarray:
    """(20,) the scale of each joint's bone from the (G,) group scales (1 for the root)."""
    group_scales = np.asarray(group_scales, dtype=np.float64)
    if group_scales.shape != (N_GROUPS,) or not np.all(np.isfinite(group_scales)) or np.any(group_scales <= 0):
        raise ValueError(f"`group_scales` must be ({N_GROUPS},) positive, got {group_scales!r}")
    return np.where(GROUP_OF_JOINT.any(axis=1), GROUP_OF_JOINT @ group_scales, 1.0)


def personal_body(base: BodyModel, group_scales: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rest joints (20, 3) and rest vertices (n, 3) of ``base`` in the shape ``group_scales``:
    bones longer or shorter, not thicker (the prepared cloud's silhouette is eroded by the
    contour removal, so thickness would bias the lengths; see ``scaled_rest``)."""
    return scaled_rest(
        base.rest_joints, base.rest_vertices, base.weights, joint_scales(group_scales), lengths_only=True
    )


@dataclass(frozen=True, slots=True)
class ShapeParams:
    """Parameters of :class:`ShapeEstimator`."""

    #: Group scales stay within these (the CMU and MakeHuman bodies span about 0.85-1.15).
    min_scale: float = 0.75
    max_scale: float = 1.35
    #: Frames observed at full gain before the gain falls (``ShapeEstimator``), and the
    #: least gain it keeps.
    settle_frames: int = 60
    min_gain: float = 0.05
    #: The Gauss-Newton step is taken this many times over: its curvature counts the pairs
    #: that slide along the surface as the shape changes, several times the cost's own.
    relaxation: float = 2.0
    #: Weights of the pulls towards the model's own size (the mean log scale towards 0) and
    #: its own proportions (every group's log scale towards the mean), in units of one
    #: frame's information (~2-60 per group for a body at 3 m).  The depth does not tell
    #: well where the torso ends and the legs begin, or where the upper arm ends.  A weak
    #: pull to the size (0.2, 2026-12-22; 1.0 before) lets a small or tall person's size
    #: through: the simulated other bodies 81.6 -> 75.8 mm, UTD-MHAD 68.4 -> 67.6 mm (0.1:
    #: 79.7, 0.3: 78.5, 0.5: 79.8 mm on the simulated bodies).
    prior_weight: float = 0.2
    proportion_weight: float = 20.0
    #: Only frames whose winning fit is this close (mean C -> cloud distance, metres) inform
    #: the shape: a fit that has lost the body says nothing about its proportions.
    max_fit_distance_m: float = 0.06

    def __post_init__(self) -> None:
        if not 0 < self.min_scale < 1 < self.max_scale:
            raise ValueError(f"need 0 < min_scale < 1 < max_scale, got {self.min_scale}, {self.max_scale}")
        if self.settle_frames < 1 or not 0 < self.min_gain <= 1:
            raise ValueError(
                f"need settle_frames >= 1 and 0 < min_gain <= 1, got {self.settle_frames}, {self.min_gain}"
            )
        if not self.prior_weight > 0 or not self.max_fit_distance_m > 0:
            raise ValueError("`prior_weight` and `max_fit_distance_m` must be positive")


class ShapeEstimator:
    """The running estimate of a person's group scales (see the module docstring).

    Each observed frame's joint pose-and-shape Gauss-Newton step for the shape (the pose
    eliminated) is taken, times a gain: 1 for the first ``settle_frames`` frames, then
    falling as ``settle_frames / frames`` (a stochastic approximation: the estimate settles
    where the frames' steps average to zero) down to ``min_gain``, so it keeps refining.

    Parameters
    ----------
    base : BodyModel
        The tracking model: the estimate's shape 1 and its mesh.
    params : ShapeParams
    """

    def __init__(self, base: BodyModel, params: ShapeParams = ShapeParams()) -> None:
        self.base = base
        self.params = params
        mean = np.full((N_GROUPS, N_GROUPS), 1.0 / N_GROUPS)
        self._prior = params.prior_weight * mean + params.proportion_weight * (np.eye(N_GROUPS) - mean)
        # The C vertices that inform the shape: all but the hands' and feet's.
        self._informing = ~np.isin(base.segment[base.correspondence_vertices], THIN_PARTS)
        self.reset()

    def reset(self) -> None:
        """Forget everything seen (a new person)."""
        self._log_scales = np.zeros(N_GROUPS)
        self.frames = 0

    @property
    def group_scales(self) -> np.ndarray:
        """(G,) the current estimate (all 1 before any frame)."""
        return np.exp(self._log_scales)

    def observe(
        self,
        optimiser: LocalOptimiser,
        group_scales: np.ndarray,
        pose: Pose,
        index: CloudIndex,
        *,
        depth_m: np.ndarray | None = None,
        silhouette: Silhouette | None = None,
    ) -> None:
        """Fold in one frame: ``pose`` fitted by ``optimiser``, whose body is ``base`` in
        the shape ``group_scales``, to the cloud of ``index`` (and the frame's depth and
        silhouette, as the fit saw them)."""
        p = self.params
        information, gradient = optimiser.shape_information(
            pose,
            index,
            GROUP_OF_JOINT,
            depth_m=depth_m,
            silhouette=silhouette,
            vertices=self._informing,
        )
        if not information.any():
            return
        current = np.log(np.asarray(group_scales, dtype=np.float64))
        # The step towards the frame's estimate, pulled weakly to the model's own size and
        # more firmly to its own proportions (a person's parts scale together).
        step = -np.linalg.solve(information + self._prior, gradient + self._prior @ current)
        self.frames += 1
        gain = max(min(1.0, p.settle_frames / self.frames), p.min_gain)
        target = self._log_scales + gain * (current + p.relaxation * step - self._log_scales)
        self._log_scales = np.clip(target, math.log(p.min_scale), math.log(p.max_scale))
