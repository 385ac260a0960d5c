"""Motion clips: the source skeleton's motion as loaded, and our 20-joint chain's motion.

Two types:

- :class:`SourceMotion` is what the loaders (:mod:`depthpose.motion.asf`,
  :mod:`depthpose.motion.bvh`) return: the source skeleton's bones, each with its start
  (*head*) and end (*tail*) in world coordinates per frame and its world rotation relative
  to the rest pose.  Metres, +Y up, the source's own rest frame.
- :class:`Motion` is a pose sequence of our chain (:mod:`depthpose.skeleton`) in the pose
  convention of :mod:`depthpose.kinematics` (root position plus 20 rotations), what
  :func:`depthpose.motion.retarget.retarget` produces and the pose database consumes.

Both loaders raise :class:`MotionFormatError` for malformed files.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from depthpose.kinematics import forward_kinematics
from depthpose.skeleton import N_JOINTS

#: Two sample times closer than this (seconds) are the same time: float round-off in
#: ``k / fps`` must not drop or add a frame in :meth:`Motion.resample` and :meth:`Motion.slice_time`.
TIME_TOLERANCE_S = 1e-9


class MotionFormatError(ValueError):
    """A motion or skeleton file that cannot be read: names the file, the line and the reason.

    ``str(error)`` reads ``"02_01.amc line 57: expected 3 values for lfemur, got 2"``; the
    parts are kept as ``file``, ``line`` (``None`` when the problem has no single line) and
    ``reason``.
    """

    def __init__(self, file: str | os.PathLike, line: int | None, reason: str):
        self.file = os.path.basename(os.fspath(file))
        self.line = line
        self.reason = reason
        where = self.file if line is None else f"{self.file} line {line}"
        super().__init__(f"{where}: {reason}")


def _frozen_array(value, name: str, shape: tuple[int | None, ...], dtype=np.float64) -> np.ndarray:
    """A read-only copy of ``value`` as ``dtype``, checked against ``shape`` (None = any size)."""
    array = np.array(value, dtype=dtype)
    if array.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, array.shape)):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"`{name}` must be {want}, got {array.shape}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class SourceMotion:
    """The motion of a source (mocap) skeleton: per-frame bone positions and rotations.

    Every bone has a *head* (its start, the joint it pivots about) and a *tail* (its end,
    where its children start).  The root is bone 0, a bone of length zero at the root
    position.  ``rotations[t, b]`` is bone b's world rotation relative to the rest pose:
    ``tails - heads == rotations @ (rest_tails - rest_heads)`` in every frame, and in the
    rest pose every rotation is the identity.

    Attributes
    ----------
    fps : float
        Frames per second.
    source : str
        The motion file's name.
    bone_names : tuple of str, (B,)
        Bone names as in the file (CMU ASF names such as ``lfemur``, or BVH joint names).
    parents : (B,) int64
        Parent bone of every bone, -1 for the root; parents come before children.
    rest_heads, rest_tails : (B, 3) float64
        The rest pose, metres, +Y up.
    heads, tails : (T, B, 3) float64
        Bone starts and ends per frame, metres, world frame (+Y up, the floor near y = 0).
    rotations : (T, B, 3, 3) float64
        World rotation of every bone relative to the rest pose.
    """

    fps: float
    source: str
    bone_names: tuple[str, ...]
    parents: np.ndarray
    rest_heads: np.ndarray
    rest_tails: np.ndarray
    heads: np.ndarray
    tails: np.ndarray
    rotations: np.ndarray

    def __post_init__(self) -> None:
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"`fps` must be a positive number, got {self.fps!r}")
        n = len(self.bone_names)
        object.__setattr__(self, "bone_names", tuple(self.bone_names))
        object.__setattr__(self, "parents", _frozen_array(self.parents, "parents", (n,), np.int64))
        if self.parents[0] != -1 or np.any(self.parents[1:] < 0) or np.any(self.parents[1:] >= np.arange(1, n)):
            raise ValueError(f"`parents` must start with -1 and list parents before children, got {self.parents}")
        for name in ("rest_heads", "rest_tails"):
            object.__setattr__(self, name, _frozen_array(getattr(self, name), name, (n, 3)))
        t = np.shape(self.heads)[0] if np.ndim(self.heads) == 3 else None
        for name in ("heads", "tails"):
            object.__setattr__(self, name, _frozen_array(getattr(self, name), name, (t, n, 3)))
        object.__setattr__(self, "rotations", _frozen_array(self.rotations, "rotations", (t, n, 3, 3)))

    @property
    def n_frames(self) -> int:
        return self.heads.shape[0]

    def bone_index(self, name: str) -> int:
        """Index of the bone called ``name`` (exact spelling)."""
        try:
            return self.bone_names.index(name)
        except ValueError:
            raise KeyError(f"no bone {name!r} in {self.source}") from None


@dataclass(frozen=True)
class Motion:
    """A pose sequence of our 20-joint chain, sampled at a constant frame rate.

    The pose convention is that of :func:`depthpose.kinematics.forward_kinematics`.

    Attributes
    ----------
    fps : float
        Frames per second.
    root_position : (T, 3) float64
        World position of HipCenter per frame, metres.
    rotations : (T, 20, 3, 3) float64
        ``rotations[:, 0]`` the root's global orientation, ``rotations[:, c]`` the local
        rotation of the bone parent(c) -> c in its parent's frame.
    source : str
        Where the motion came from (the motion file's name).
    joints : (T, 20, 3) float64 or None
        Our 20 joints as measured on the source skeleton (metres, source scale), the
        positions the retargeting followed; None when not known.
    """

    fps: float
    root_position: np.ndarray
    rotations: np.ndarray
    source: str
    joints: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"`fps` must be a positive number, got {self.fps!r}")
        root = _frozen_array(self.root_position, "root_position", (None, 3))
        t = root.shape[0]
        if t == 0:
            raise ValueError("a Motion needs at least one frame, `root_position` is empty")
        object.__setattr__(self, "root_position", root)
        object.__setattr__(self, "rotations", _frozen_array(self.rotations, "rotations", (t, N_JOINTS, 3, 3)))
        if self.joints is not None:
            object.__setattr__(self, "joints", _frozen_array(self.joints, "joints", (t, N_JOINTS, 3)))

    @property
    def n_frames(self) -> int:
        return self.root_position.shape[0]

    @property
    def duration(self) -> float:
        """Seconds covered by the clip, ``n_frames / fps`` (each frame lasts 1 / fps)."""
        return self.n_frames / self.fps

    def times(self) -> np.ndarray:
        """(T,) float64 sample time of every frame, seconds from the first frame."""
        return np.arange(self.n_frames) / self.fps

    def joint_positions(self, rest_joints: np.ndarray) -> np.ndarray:
        """(T, 20, 3) joint positions of a body whose rest pose is ``rest_joints`` (20, 3)."""
        return forward_kinematics(rest_joints, self.root_position, self.rotations)[0]

    def resample(self, fps: float) -> Motion:
        """The motion sampled at ``fps``: frames at ``k / fps`` from the first frame's time
        up to the last frame's time.

        Rotations are interpolated by slerp (per joint, the shorter way), positions
        linearly.  At times shared with the original samples (every 4th frame when going
        from 120 to 30 fps) the poses are the original ones.
        """
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"`fps` must be a positive number, got {fps!r}")
        last = (self.n_frames - 1) / self.fps
        n_new = int(np.floor(last * fps + TIME_TOLERANCE_S * fps)) + 1
        position = np.arange(n_new) * (self.fps / fps)  # fractional source frame
        i0 = np.minimum(np.floor(position + TIME_TOLERANCE_S * self.fps).astype(np.int64), max(self.n_frames - 2, 0))
        i1 = np.minimum(i0 + 1, self.n_frames - 1)
        w = np.clip(position - i0, 0.0, 1.0)
        w[np.abs(w) < TIME_TOLERANCE_S * self.fps] = 0.0

        def lerp(a: np.ndarray) -> np.ndarray:
            wb = w.reshape((-1,) + (1,) * (a.ndim - 1))
            return (1.0 - wb) * a[i0] + wb * a[i1]

        return Motion(
            fps=float(fps),
            root_position=lerp(self.root_position),
            rotations=slerp_matrices(self.rotations[i0], self.rotations[i1], w[:, None]),
            source=self.source,
            joints=None if self.joints is None else lerp(self.joints),
        )

    def slice_time(self, start_s: float, duration_s: float) -> Motion:
        """The frames whose times lie in ``[start_s, start_s + duration_s)``, no interpolation."""
        if not (np.isfinite(start_s) and 0.0 <= start_s):
            raise ValueError(f"`start_s` must be >= 0 seconds, got {start_s!r}")
        if not (np.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"`duration_s` must be > 0 seconds, got {duration_s!r}")
        t = self.times()
        keep = (t >= start_s - TIME_TOLERANCE_S) & (t < start_s + duration_s - TIME_TOLERANCE_S)
        if not np.any(keep):
            raise ValueError(
                f"`start_s` = {start_s} s is past the end of the clip ({self.n_frames} frames, {self.duration:.3f} s)"
            )
        return Motion(
            fps=self.fps,
            root_position=self.root_position[keep],
            rotations=self.rotations[keep],
            source=self.source,
            joints=None if self.joints is None else self.joints[keep],
        )


# ---------------------------------------------------------------------------------------
# Rotation helpers used by the loaders and the resampling

_BASIC_AXES = {"x": 0, "y": 1, "z": 2}


def axis_rotations(axis: str, angles: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations by ``angles`` (..., radians) about the x, y or z axis."""
    if axis not in _BASIC_AXES:
        raise ValueError(f"`axis` must be 'x', 'y' or 'z', got {axis!r}")
    angles = np.asarray(angles, dtype=np.float64)
    i = _BASIC_AXES[axis]
    j, k = (i + 1) % 3, (i + 2) % 3
    c, s = np.cos(angles), np.sin(angles)
    out = np.zeros(angles.shape + (3, 3))
    out[..., i, i] = 1.0
    out[..., j, j] = c
    out[..., k, k] = c
    out[..., j, k] = -s
    out[..., k, j] = s
    return out


def compose_axis_rotations(axes: str, angles: np.ndarray) -> np.ndarray:
    """The product ``R_{axes[0]}(angles[..., 0]) @ R_{axes[1]}(angles[..., 1]) @ ...``.

    Parameters
    ----------
    axes : str
        Axis letters, e.g. ``"zyx"``; may be empty (the identity).
    angles : (..., len(axes)) float
        Radians.

    Returns
    -------
    (..., 3, 3) float64
    """
    angles = np.asarray(angles, dtype=np.float64)
    if angles.shape[-1:] != (len(axes),):
        raise ValueError(f"`angles` must be (..., {len(axes)}) for axes {axes!r}, got {angles.shape}")
    out = np.broadcast_to(np.eye(3), angles.shape[:-1] + (3, 3)).copy()
    for n, axis in enumerate(axes):
        out = out @ axis_rotations(axis, angles[..., n])
    return out


def slerp_matrices(r0: np.ndarray, r1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation between rotation matrices, the shorter way round.

    Parameters
    ----------
    r0, r1 : (..., 3, 3) float
        Rotations at weights 0 and 1.
    w : (...) float, broadcastable to the batch shape
        Interpolation weights in [0, 1].

    Returns
    -------
    (..., 3, 3) float64
    """
    r0 = np.asarray(r0, dtype=np.float64)
    batch = r0.shape[:-2]
    q0 = Rotation.from_matrix(r0.reshape(-1, 3, 3)).as_quat().reshape(batch + (4,))
    q1 = Rotation.from_matrix(np.asarray(r1, dtype=np.float64).reshape(-1, 3, 3)).as_quat().reshape(batch + (4,))
    w = np.broadcast_to(np.asarray(w, dtype=np.float64), batch)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0.0, -q1, q1)  # q and -q are the same rotation
    dot = np.clip(np.abs(dot), 0.0, 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    # Strategy: the slerp weights sin((1-w)theta)/sin(theta), sin(w theta)/sin(theta);
    # for nearly equal rotations (sin -> 0) they tend to 1-w and w (plain lerp).
    small = sin < 1e-9
    safe = np.where(small, 1.0, sin)
    a = np.where(small, 1.0 - w, np.sin((1.0 - w) * theta) / safe)
    b = np.where(small, w, np.sin(w * theta) / safe)
    q = a * q0 + b * q1
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(batch + (3, 3))
