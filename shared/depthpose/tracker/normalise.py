"""Pose normalisation (paper Sect. 2): the root to the origin, the body facing the camera.

Every database pose and every query of the lookup is normalised the same way: the root
(HipCenter) moves to the origin and the pose turns about the vertical axis until the body
faces the camera (faces -Z in the camera frame: +Y up, +Z away from the camera, +X to the
camera's left).  The heading of a pose comes from its joints (:func:`facing_direction`);
the tracker's viewing direction of a depth frame is :mod:`depthpose.tracker.viewdir`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from depthpose.geometry import cross
from depthpose.skeleton import JOINT_INDEX, N_JOINTS

#: The joints whose least-squares plane is the torso (what the tracker's depth plane fit sees).
TORSO_JOINTS: NDArray[np.intp] = np.array(
    [JOINT_INDEX[n] for n in ("ShoulderLeft", "ShoulderRight", "HipLeft", "HipRight", "Spine", "ShoulderCenter")],
    dtype=np.intp,
)

#: When the torso normal is within ~12 degrees of vertical (its horizontal part shorter than
#: this: the torso tilted by more than ~78 degrees, lying or bent over), the normal says little
#: about the heading, which then comes from the left-right axis of shoulders and hips
#: instead (0.04 % of the CMU frames).
MIN_HORIZONTAL_NORMAL = 0.2

_UP = np.array([0.0, 1.0, 0.0])
_SL, _SR = JOINT_INDEX["ShoulderLeft"], JOINT_INDEX["ShoulderRight"]
_HL, _HR = JOINT_INDEX["HipLeft"], JOINT_INDEX["HipRight"]
_HC, _SC = JOINT_INDEX["HipCenter"], JOINT_INDEX["ShoulderCenter"]


def facing_direction(joints: NDArray) -> NDArray[np.float64]:
    """Unit horizontal direction the body faces (paper Sect. 2, viewing direction).

    The direction is the normal of the least-squares plane through the torso joints
    (:data:`TORSO_JOINTS`), oriented to the front of the body (the side of
    ``left x spine``, where ``left = (ShoulderLeft - ShoulderRight) + (HipLeft - HipRight)``
    and ``spine = ShoulderCenter - HipCenter``) and projected on the horizontal plane. When
    that projection is shorter than :data:`MIN_HORIZONTAL_NORMAL` (lying, bent over) the
    heading is ``left x up`` instead.

    Parameters
    ----------
    joints : (..., 20, 3) float
        Joint positions, +Y up.

    Returns
    -------
    direction : (..., 3) float64
        Unit vectors with zero Y component.
    """
    joints = check_joints(joints, "joints")
    torso = joints[..., TORSO_JOINTS, :]
    centred = torso - torso.mean(axis=-2, keepdims=True)
    cov = np.einsum("...ni,...nj->...ij", centred, centred)
    normal = np.linalg.eigh(cov)[1][..., :, 0]  # eigenvector of the smallest eigenvalue
    left = (joints[..., _SL, :] - joints[..., _SR, :]) + (joints[..., _HL, :] - joints[..., _HR, :])
    front = cross(left, joints[..., _SC, :] - joints[..., _HC, :])
    normal = np.where((np.sum(normal * front, axis=-1) < 0.0)[..., None], -normal, normal)
    horizontal = normal * np.array([1.0, 0.0, 1.0])
    length = np.linalg.norm(horizontal, axis=-1)
    fallback = cross(left, _UP)
    use_fallback = (length < MIN_HORIZONTAL_NORMAL)[..., None]
    direction = np.where(use_fallback, fallback, horizontal)
    return direction / np.maximum(np.linalg.norm(direction, axis=-1, keepdims=True), 1e-12)


def facing_angle(joints: NDArray) -> NDArray[np.float64]:
    """Heading of the body about +Y, radians (paper Sect. 2).

    The angle ``a`` such that the rotation by ``a`` about +Y takes +Z (the model's rest
    facing) onto :func:`facing_direction`: ``a = atan2(d_x, d_z)``. A body facing the camera
    (-Z) has ``a = +-pi``.

    Parameters
    ----------
    joints : (..., 20, 3) float

    Returns
    -------
    angle : (...) float64 in (-pi, pi]
    """
    d = facing_direction(joints)
    return np.arctan2(d[..., 0], d[..., 2])


def yaw_matrix(angle: NDArray | float) -> NDArray[np.float64]:
    """(..., 3, 3) rotations by ``angle`` radians about +Y."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack([c, zero, s, zero, one, zero, -s, zero, c], axis=-1).reshape(angle.shape + (3, 3))


def normalise_pose(
    root_position: NDArray, rotations: NDArray, joints: NDArray
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Move the root to the origin and turn the body to face the camera (paper Sect. 2).

    The pose turns about +Y by ``pi - facing_angle(joints)``, so that it faces -Z: in the
    camera frame (+X to the camera's left) its left side is then at -X. Both the joints and
    the root orientation turn, so forward kinematics of the returned rotations with the root
    at the origin reproduces the returned joints.

    Parameters
    ----------
    root_position : (..., 3) float
        Root (HipCenter) position of each pose.
    rotations : (..., 20, 3, 3) float
        ``rotations[..., 0, :, :]`` the global root orientation, the others local bone
        rotations (see :mod:`depthpose.kinematics`).
    joints : (..., 20, 3) float
        The joint positions of the same poses (forward kinematics of the above).

    Returns
    -------
    joints : (..., 20, 3) float64
        Normalised joints, root at the origin.
    rotations : (..., 20, 3, 3) float64
        The rotations with the root orientation turned; the local rotations are unchanged.
    """
    joints = check_joints(joints, "joints")
    rotations = np.asarray(rotations, dtype=np.float64)
    root_position = np.asarray(root_position, dtype=np.float64)
    batch = joints.shape[:-2]
    if rotations.shape != batch + (N_JOINTS, 3, 3):
        raise ValueError(f"`rotations` must be {batch + (N_JOINTS, 3, 3)}, got {rotations.shape}")
    if root_position.shape != batch + (3,):
        raise ValueError(f"`root_position` must be {batch + (3,)}, got {root_position.shape}")
    turn = yaw_matrix(np.pi - facing_angle(joints))  # (..., 3, 3)
    out_joints = np.einsum("...ij,...nj->...ni", turn, joints - root_position[..., None, :])
    out_rotations = rotations.copy()
    out_rotations[..., 0, :, :] = turn @ rotations[..., 0, :, :]
    return out_joints, out_rotations


def check_joints(joints: NDArray, name: str) -> NDArray[np.float64]:
    """``joints`` as float64, checked to be (..., 20, 3); the error names the argument ``name``."""
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim < 2 or joints.shape[-2:] != (N_JOINTS, 3):
        raise ValueError(f"`{name}` must be (..., {N_JOINTS}, 3), got {joints.shape}")
    return joints
