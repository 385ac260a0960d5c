"""Forward kinematics of the 20-joint chain (paper Sect. 2).

A pose is ``root_position (3,)`` plus ``rotations (20, 3, 3)``: ``rotations[0]`` is the
global orientation of the root (HipCenter), ``rotations[c]`` for ``c > 0`` the local
rotation of the bone ``parent(c) -> c`` in its parent's frame.  In the rest pose every
rotation is the identity and the joints sit at ``rest_joints``.  Then::

    G[0] = R[0]                 G[c] = G[parent(c)] @ R[c]
    p[0] = root_position        p[c] = p[parent(c)] + G[c] @ (rest[c] - rest[parent(c)])

so the rotation stored at joint ``c`` turns the bone that ends at ``c`` (pivoting at the
parent joint) and everything below it.  The body model, motion retargeting, the pose
database and the local optimisation all use this one definition.
"""

from __future__ import annotations

import numpy as np

from depthpose.skeleton import N_JOINTS, PARENTS


def forward_kinematics(
    rest_joints: np.ndarray, root_position: np.ndarray, rotations: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions and global rotations of one pose or a batch of poses.

    Parameters
    ----------
    rest_joints : (20, 3) float
        Rest-pose joint positions (metres, model frame).
    root_position : (..., 3) float
        World position of the root joint.
    rotations : (..., 20, 3, 3) float
        Root orientation and local bone rotations.

    Returns
    -------
    positions : (..., 20, 3) float64
    global_rotations : (..., 20, 3, 3) float64
    """
    rest_joints = np.asarray(rest_joints, dtype=np.float64)
    rotations = np.asarray(rotations, dtype=np.float64)
    root_position = np.asarray(root_position, dtype=np.float64)
    if rest_joints.shape != (N_JOINTS, 3):
        raise ValueError(f"`rest_joints` must be ({N_JOINTS}, 3), got {rest_joints.shape}")
    if rotations.shape[-3:] != (N_JOINTS, 3, 3):
        raise ValueError(f"`rotations` must be (..., {N_JOINTS}, 3, 3), got {rotations.shape}")
    batch = rotations.shape[:-3]
    if root_position.shape != batch + (3,):
        raise ValueError(f"`root_position` must be {batch + (3,)}, got {root_position.shape}")
    offsets = rest_joints - rest_joints[np.maximum(PARENTS, 0)]
    glob = np.empty_like(rotations)
    pos = np.empty(batch + (N_JOINTS, 3))
    glob[..., 0, :, :] = rotations[..., 0, :, :]
    pos[..., 0, :] = root_position
    for c in range(1, N_JOINTS):
        p = PARENTS[c]
        glob[..., c, :, :] = glob[..., p, :, :] @ rotations[..., c, :, :]
        pos[..., c, :] = pos[..., p, :] + glob[..., c, :, :] @ offsets[c]
    return pos, glob


def identity_rotations(batch: tuple[int, ...] = ()) -> np.ndarray:
    """(..., 20, 3, 3) identity rotations: the rest pose."""
    return np.broadcast_to(np.eye(3), batch + (N_JOINTS, 3, 3)).copy()
