"""The 20-joint kinematic chain with the Kinect v1 joint names (paper Sect. 2).

Every part of depthpose (body model, motion retargeting, simulator ground truth,
tracker output, messages) speaks of joints by these names and in this order.

Convention: each non-root joint ``c`` owns the *bone* from its parent to ``c``;
the local rotation stored for ``c`` turns that bone (pivoting at the parent
joint) and everything below it.  The root ``HipCenter`` carries the global
translation and orientation of the body.
"""

from __future__ import annotations

import numpy as np

JOINT_NAMES: tuple[str, ...] = (
    "HipCenter",
    "Spine",
    "ShoulderCenter",
    "Head",
    "ShoulderLeft",
    "ElbowLeft",
    "WristLeft",
    "HandLeft",
    "ShoulderRight",
    "ElbowRight",
    "WristRight",
    "HandRight",
    "HipLeft",
    "KneeLeft",
    "AnkleLeft",
    "FootLeft",
    "HipRight",
    "KneeRight",
    "AnkleRight",
    "FootRight",
)
N_JOINTS = len(JOINT_NAMES)
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}

_PARENT_NAMES: dict[str, str | None] = {
    "HipCenter": None,
    "Spine": "HipCenter",
    "ShoulderCenter": "Spine",
    "Head": "ShoulderCenter",
    "ShoulderLeft": "ShoulderCenter",
    "ElbowLeft": "ShoulderLeft",
    "WristLeft": "ElbowLeft",
    "HandLeft": "WristLeft",
    "ShoulderRight": "ShoulderCenter",
    "ElbowRight": "ShoulderRight",
    "WristRight": "ElbowRight",
    "HandRight": "WristRight",
    "HipLeft": "HipCenter",
    "KneeLeft": "HipLeft",
    "AnkleLeft": "KneeLeft",
    "FootLeft": "AnkleLeft",
    "HipRight": "HipCenter",
    "KneeRight": "HipRight",
    "AnkleRight": "KneeRight",
    "FootRight": "AnkleRight",
}
#: Parent index of every joint, -1 for the root; parents come before children.
PARENTS: np.ndarray = np.array(
    [-1 if (p := _PARENT_NAMES[n]) is None else JOINT_INDEX[p] for n in JOINT_NAMES],
    dtype=np.int64,
)

#: The 5 end effectors of the feature vector, in the paper's order (Sect. 2):
#: left hand, right hand, left foot, right foot, head.
END_EFFECTORS: tuple[str, ...] = ("HandLeft", "HandRight", "FootLeft", "FootRight", "Head")
END_EFFECTOR_INDEX: np.ndarray = np.array([JOINT_INDEX[n] for n in END_EFFECTORS], dtype=np.int64)

#: Bones of the chain as (parent, child) index pairs, for drawing and bone lengths.
BONES: tuple[tuple[int, int], ...] = tuple((int(PARENTS[c]), c) for c in range(1, N_JOINTS))

#: Per-joint tracking states, as in the Kinect SDK.
TRACKING_STATES: tuple[str, ...] = ("not_tracked", "inferred", "tracked")


def children(joint: int) -> list[int]:
    """Indices of the joints whose parent is ``joint``."""
    return [int(c) for c in np.flatnonzero(PARENTS == joint)]


def descendants_mask() -> np.ndarray:
    """(20, 20) bool: ``mask[j, k]`` is True when joint k is j itself or below j."""
    mask = np.eye(N_JOINTS, dtype=bool)
    for k in range(N_JOINTS):
        p = PARENTS[k]
        while p >= 0:
            mask[p, k] = True
            p = PARENTS[p]
    return mask
