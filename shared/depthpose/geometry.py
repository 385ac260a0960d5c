"""Rotations and rigid transforms in numpy (axis-angle vectors and 3x3 matrices)."""

from __future__ import annotations

import numpy as np

_EPS = 1e-12


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products of broadcast (..., 3) vectors, as ``np.cross`` without its per-call
    overhead (numpy 2.4: ~45 us for one pair, this ~3 us; it sits in the lookup's path)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: (..., 3) axis-angle vectors (radians) -> (..., 3, 3) matrices."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(rotvec, axis=-1)[..., None, None]
    k = rotvec / np.maximum(theta[..., 0], _EPS)
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    kmat = np.stack([zero, -kz, ky, kz, zero, -kx, -ky, kx, zero], axis=-1).reshape(rotvec.shape[:-1] + (3, 3))
    eye = np.broadcast_to(np.eye(3), kmat.shape)
    return eye + np.sin(theta) * kmat + (1.0 - np.cos(theta)) * (kmat @ kmat)


def matrix_to_rotvec(matrix: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 3) axis-angle vectors with angle in [0, pi]."""
    matrix = np.asarray(matrix, dtype=np.float64)
    trace = np.trace(matrix, axis1=-2, axis2=-1)
    cos = np.clip((trace - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    axis = np.stack(
        [
            matrix[..., 2, 1] - matrix[..., 1, 2],
            matrix[..., 0, 2] - matrix[..., 2, 0],
            matrix[..., 1, 0] - matrix[..., 0, 1],
        ],
        axis=-1,
    )
    sin = np.sin(theta)
    small = sin < 1e-6
    out = np.where(small[..., None], 0.5 * axis, axis * (theta / np.maximum(2.0 * sin, _EPS))[..., None])
    # Near pi the antisymmetric part vanishes: take the axis from the symmetric part.
    near_pi = small & (cos < 0.0)
    if np.any(near_pi):
        sym = (matrix[near_pi] + np.eye(3)) / 2.0
        diag = np.clip(np.diagonal(sym, axis1=-2, axis2=-1), 0.0, None)
        ax = np.sqrt(diag)
        i = np.argmax(ax, axis=-1)
        rows = sym[np.arange(len(i)), i]
        ax = rows / np.maximum(np.sqrt(np.take_along_axis(diag, i[:, None], -1)), _EPS)
        out[near_pi] = ax * theta[near_pi][:, None]
    return out


def rotation_about(axis: str, angle: float) -> np.ndarray:
    """3x3 rotation by ``angle`` radians about the x, y or z axis."""
    c, s = np.cos(angle), np.sin(angle)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    if axis == "z":
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    raise ValueError(f"`axis` must be 'x', 'y' or 'z', got {axis!r}")


def camera_tilt(pitch_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """(3, 3) rotation of level-frame points (Y up) into the frame of a camera looking down by
    ``pitch_deg`` and rolled by ``roll_deg`` about its optical axis (the angles that
    :attr:`depthpose.tracker.floor.Floor.pitch_deg` and ``roll_deg`` measure from the floor)."""
    return rotation_about("z", -np.deg2rad(roll_deg)) @ rotation_about("x", -np.deg2rad(pitch_deg))


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest 3x3 rotation taking direction ``a`` onto direction ``b``."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    v = np.cross(a, b)
    s = np.linalg.norm(v)
    c = float(np.dot(a, b))
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        # Opposite directions: turn by pi about any axis orthogonal to a.
        ortho = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(ortho) < 1e-6:
            ortho = np.cross(a, [0.0, 1.0, 0.0])
        return rotvec_to_matrix(np.pi * ortho / np.linalg.norm(ortho))
    return rotvec_to_matrix(v / s * np.arctan2(s, c))
