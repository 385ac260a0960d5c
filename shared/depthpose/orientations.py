"""Joint orientations as unit quaternions, and the forward kinematics that they define.

Every joint ``j`` has two orientations, as the Kinect SDK gave them (its ``BoneOrientation``):

- **absolute** ``Q_j``: the orientation of the bone that ends at ``j`` (from its parent joint to
  ``j``) in the camera frame: the columns of its matrix are the bone's axes in camera
  coordinates;
- **hierarchical** ``h_j = Q_parent(j)^-1 Q_j``: the same relative to the parent's bone
  (for the root, HipCenter, ``h_0 = Q_0``: relative to the camera).

**Quaternions** are ``(w, x, y, z)``, scalar first, unit length, ``w >= 0``; a quaternion
rotates a vector ``v`` as ``q v q*`` (the matrix of :func:`quaternion_to_matrix`).

**Bone axes** (as in the Kinect SDK): a bone's **+Y runs along the bone, from the parent joint
to the joint**; +X is the bone's flexion axis, ``y x forward`` in the body's rest pose, so that
a bone that hangs down (a thigh) has +X to the person's right and +Z forward; ``z = x x y``.
The root's axes are the body's: +Y up the spine, +Z the way the body faces, +X the person's
left.  (These are the anatomical frames of ``depthpose.body.model.joint_frames``, turned with
the bones.)

**Forward kinematics.** The bones turn about the body model's joints, the *pivots*; with the
person's bone lengths ``L_j`` (the bone parent -> ``j``; 0 for the root)::

    pivot_0 = root_position            pivot_j = pivot_parent(j) + L_j Q_j (0, 1, 0)
    joint_j = pivot_j + Q_j d_j

``joint_j`` is where the Kinect SDK puts the joint of that name (the ``joints`` of a pose,
``depthpose.body.kinect``): a fixed offset ``d_j`` (``joint_offsets``) from the pivot, in the
bone's axes, that is the same for every frame of one person (it scales with their stature).
So the orientations, the bone lengths and the offsets reproduce every joint exactly (to
rounding); an avatar is driven by the hierarchical orientations and the root's position.

This module is the wire layer's (numpy only, no tracker): the tracker computes the
orientations (:meth:`depthpose.body.model.BodyModel.orientations`), the messages carry them,
clients and the BVH writer (:mod:`depthpose.takes`) read them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from depthpose.skeleton import N_JOINTS, PARENTS

#: The bone axis that runs along the bone (parent -> joint), as a vector in the bone's axes.
BONE_AXIS: np.ndarray = np.array([0.0, 1.0, 0.0])
BONE_AXIS.flags.writeable = False

#: How far from 1 the norm of a quaternion read from outside (a message, a file) may be.
UNIT_TOLERANCE = 1e-6


def bone_axes(directions: ArrayLike) -> np.ndarray:
    """(..., 3, 3) the axes (columns x, y, z) of bones along (..., 3) ``directions`` at rest.

    The rule of the module docstring, the one home of it (the body model's joint frames,
    ``depthpose.body.model.joint_frames``, and the BVH rest pose, :mod:`depthpose.takes`, use
    it): ``y`` along the bone, ``x = y x forward`` (forward = +Z; for a bone within about 17
    degrees of the forward axis, a foot, ``x = y x up``), ``z = x x y``.
    """
    y = np.asarray(directions, dtype=np.float64)
    y = y / np.linalg.norm(y, axis=-1, keepdims=True)
    x = np.cross(y, [0.0, 0.0, 1.0])
    along_view = np.linalg.norm(x, axis=-1) < 0.3
    x = np.where(along_view[..., None], np.cross(y, [0.0, 1.0, 0.0]), x)
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    return np.stack([x, y, np.cross(x, y)], axis=-1)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z) -> (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def matrix_to_quaternion(matrix: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (w, x, y, z), ``w >= 0``.

    Strategy (Shepperd's method): the symmetric 4x4 matrix ``K`` of the rotation's entries has
    rows ``4 q_k q``; the row of the largest diagonal entry (the largest ``|q_k|``) is normalised,
    so that no component is found by dividing by a small number.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"`matrix` must be (..., 3, 3), got {m.shape}")
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    a, b, c = m21 - m12, m02 - m20, m10 - m01  # 4 w x, 4 w y, 4 w z
    d, e, f = m01 + m10, m02 + m20, m12 + m21  # 4 x y, 4 x z, 4 y z
    k = np.stack(
        [
            np.stack([1 + m00 + m11 + m22, a, b, c], -1),
            np.stack([a, 1 + m00 - m11 - m22, d, e], -1),
            np.stack([b, d, 1 - m00 + m11 - m22, f], -1),
            np.stack([c, e, f, 1 - m00 - m11 + m22], -1),
        ],
        -2,
    )
    pick = np.argmax(np.diagonal(k, axis1=-2, axis2=-1), axis=-1)
    q = np.take_along_axis(k, pick[..., None, None], -2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The Hamilton products ``a b`` of broadcast (..., 4) quaternions (w, x, y, z): rotate
    by ``b``, then by ``a``, as the matrix product ``A @ B``."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quaternion_conjugate(q: np.ndarray) -> np.ndarray:
    """(..., 4) the inverse rotations of unit quaternions (w, -x, -y, -z)."""
    return np.asarray(q, dtype=np.float64) * np.array([1.0, -1.0, -1.0, -1.0])


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Broadcast (..., 3) vectors ``v`` rotated by (..., 4) unit quaternions ``q``."""
    return np.einsum("...ab,...b->...a", quaternion_to_matrix(q), np.asarray(v, dtype=np.float64))


def canonical(q: np.ndarray) -> np.ndarray:
    """(..., 4) the same rotations with ``w >= 0`` (q and -q are one rotation)."""
    q = np.asarray(q, dtype=np.float64)
    return np.where(q[..., :1] < 0, -q, q)


def absolute_from_hierarchical(hierarchical: np.ndarray) -> np.ndarray:
    """(..., 20, 4) absolute orientations from hierarchical ones: ``Q_j = Q_parent h_j``."""
    h = np.asarray(hierarchical, dtype=np.float64)
    out = np.empty_like(h)
    out[..., 0, :] = h[..., 0, :]
    for j in range(1, N_JOINTS):
        out[..., j, :] = quaternion_multiply(out[..., PARENTS[j], :], h[..., j, :])
    return canonical(out)


def hierarchical_from_absolute(absolute: np.ndarray) -> np.ndarray:
    """(..., 20, 4) hierarchical orientations from absolute ones: ``h_j = Q_parent^-1 Q_j``."""
    q = np.asarray(absolute, dtype=np.float64)
    out = q.copy()
    out[..., 1:, :] = quaternion_multiply(quaternion_conjugate(q[..., PARENTS[1:], :]), q[..., 1:, :])
    return canonical(out)


@dataclass(frozen=True, eq=False)
class Orientations:
    """The orientations of one pose with what forward kinematics needs (see the module docstring).

    Attributes
    ----------
    root_position : (3,) float64
        The root's pivot (the body model's HipCenter), metres, camera frame.
    absolute : (20, 4) float64
        Per joint, its bone's orientation in the camera frame, (w, x, y, z).
    hierarchical : (20, 4) float64
        Per joint, its bone's orientation relative to the parent's bone (the root's: to the camera).
    bone_lengths : (20,) float64
        The person's bone lengths, metres, of the bone parent -> joint (0 for the root).
    joint_offsets : (20, 3) float64
        Per joint, where the joint lies from its pivot, metres, in its bone's axes.
    """

    root_position: np.ndarray
    absolute: np.ndarray
    hierarchical: np.ndarray
    bone_lengths: np.ndarray
    joint_offsets: np.ndarray

    def __post_init__(self) -> None:
        shapes = {
            "root_position": (3,),
            "absolute": (N_JOINTS, 4),
            "hierarchical": (N_JOINTS, 4),
            "bone_lengths": (N_JOINTS,),
            "joint_offsets": (N_JOINTS, 3),
        }
        for name, shape in shapes.items():
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != shape:
                raise ValueError(f"`{name}` must be {shape}, got {value.shape}")
            if not np.isfinite(value).all():
                raise ValueError(f"`{name}` must be finite")
            object.__setattr__(self, name, value)
        for name in ("absolute", "hierarchical"):
            norms = np.linalg.norm(getattr(self, name), axis=1)
            if np.abs(norms - 1.0).max() > UNIT_TOLERANCE:
                bad = int(np.argmax(np.abs(norms - 1.0)))
                raise ValueError(f"`{name}[{bad}]` is not a unit quaternion (norm {norms[bad]:.9g})")
        if (self.bone_lengths < 0).any():
            raise ValueError("`bone_lengths` must be >= 0")

    @classmethod
    def from_global_rotations(
        cls,
        root_position: np.ndarray,
        global_rotations: np.ndarray,
        bone_frames: np.ndarray,
        bone_lengths: np.ndarray,
        joint_offsets: np.ndarray,
    ) -> Orientations:
        """The orientations of a pose of the body model.

        Parameters
        ----------
        root_position : (3,) float
        global_rotations : (20, 3, 3) float
            Each joint's global rotation from the rest pose (``depthpose.kinematics``).
        bone_frames : (20, 3, 3) float
            Each bone's axes at rest, as columns (x, y, z), y along the bone.
        bone_lengths : (20,) float
        joint_offsets : (20, 3) float
            The joints from the pivots at rest (model frame); turned into the bones' axes here.
        """
        frames = np.asarray(bone_frames, dtype=np.float64)
        absolute = matrix_to_quaternion(np.asarray(global_rotations, dtype=np.float64) @ frames)
        offsets = np.einsum("jba,jb->ja", frames, np.asarray(joint_offsets, dtype=np.float64))
        return cls(root_position, absolute, hierarchical_from_absolute(absolute), bone_lengths, offsets)

    def turned(self, rotation: np.ndarray) -> Orientations:
        """The orientations of the pose turned by ``rotation`` (3, 3) about the camera: every
        absolute orientation and the root's hierarchical one turn, the rest stays."""
        q = matrix_to_quaternion(np.asarray(rotation, dtype=np.float64))
        hierarchical = self.hierarchical.copy()
        hierarchical[0] = quaternion_multiply(q, hierarchical[0])
        return Orientations(
            rotate(q, self.root_position),
            canonical(quaternion_multiply(q, self.absolute)),
            canonical(hierarchical),
            self.bone_lengths,
            self.joint_offsets,
        )

    def pivots(self) -> np.ndarray:
        """(20, 3) the pivots by forward kinematics from the root (module docstring)."""
        bones = self.bone_lengths[:, None] * rotate(self.absolute, BONE_AXIS)
        out = np.empty((N_JOINTS, 3))
        out[0] = self.root_position
        for j in range(1, N_JOINTS):
            out[j] = out[PARENTS[j]] + bones[j]
        return out

    def joints(self) -> np.ndarray:
        """(20, 3) the joints (where the Kinect SDK puts them): pivots plus the turned offsets."""
        return self.pivots() + rotate(self.absolute, self.joint_offsets)

    def to_dict(self, *, digits: int = 9) -> dict[str, Any]:
        """Plain lists for JSON, rounded to ``digits`` decimals (metres and quaternion parts)."""

        def rounded(a: np.ndarray) -> list:
            return np.round(a, digits).tolist()

        return {
            "root_position": rounded(self.root_position),
            "absolute": rounded(self.absolute),
            "hierarchical": rounded(self.hierarchical),
            "bone_lengths": rounded(self.bone_lengths),
            "joint_offsets": rounded(self.joint_offsets),
        }

    @classmethod
    def from_dict(cls, data: Any) -> Orientations:
        """The orientations of :meth:`to_dict`'s dict; ``ValueError`` naming what is wrong.

        Quaternions rounded in a file are renormalised (after the check that they are near unit).
        """
        if not isinstance(data, dict):
            raise ValueError(f"orientations must be an object, got {type(data).__name__}")
        names = ("root_position", "absolute", "hierarchical", "bone_lengths", "joint_offsets")
        missing = [n for n in names if n not in data]
        if missing:
            raise ValueError(f"orientations lack `{missing[0]}`")
        try:
            values = {n: np.array(data[n], dtype=np.float64) for n in names}
        except (TypeError, ValueError):
            raise ValueError("orientations must hold numbers only") from None
        for n in ("absolute", "hierarchical"):
            if values[n].shape == (N_JOINTS, 4):
                norms = np.linalg.norm(values[n], axis=1, keepdims=True)
                if np.abs(norms - 1).max() <= 1e-4:  # rounded in a file: within a few digits
                    values[n] = values[n] / norms
        return cls(**values)
