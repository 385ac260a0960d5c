"""Depth recordings: one versioned ``.npz`` format for simulated and real sequences.

The format is specified in ``docs/recording-format.md``.  In short, arrays in a
``numpy.savez_compressed`` archive, readable without pickle:

=================  ===============  =========================================================
key                dtype, shape     meaning
=================  ===============  =========================================================
``format_version``  int, ()         :data:`FORMAT_VERSION`
``depth``           uint16 (T,H,W)  millimetres, 0 = no reading
``timestamps``      float64 (T,)    seconds, strictly increasing
``intrinsics``      float64 (4,)    fx, fy, cx, cy in pixels (the size is the depth's)
``meta``            str, ()         JSON object: camera, sensor, motion source, licence, ...
``background``      uint16 (H,W)    optional: the empty scene, for background subtraction
``joints``          float32 (T,20,3)  optional ground truth, metres, camera frame
``joint_names``     str (20,)       with ``joints``: :data:`depthpose.skeleton.JOINT_NAMES`
=================  ===============  =========================================================

Importers of other data into this format live in :mod:`depthpose.datasets`.
"""

from __future__ import annotations

import json
import logging
import os
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthpose.camera import Intrinsics
from depthpose.skeleton import JOINT_NAMES, N_JOINTS

log = logging.getLogger(__name__)

#: The version this code writes; it reads this version only.
FORMAT_VERSION = 1

_REQUIRED = ("format_version", "depth", "timestamps", "intrinsics", "meta")


class RecordingError(ValueError):
    """A recording that cannot be read, written or imported; the message names the file."""


@dataclass(frozen=True, slots=True, eq=False)
class Frame:
    """One frame of a :class:`Recording`."""

    index: int
    timestamp: float  # seconds
    depth: np.ndarray  # (H, W) uint16 millimetres, 0 = no reading
    joints: np.ndarray | None  # (20, 3) float32 metres, camera frame; None without ground truth


@dataclass(frozen=True, eq=False)
class Recording:
    """A depth sequence with its camera, optional background and ground-truth joints.

    Parameters
    ----------
    depth : (T, H, W) uint16
        Millimetres, 0 = no reading; T >= 1.
    timestamps : (T,) float
        Seconds, finite and strictly increasing (stored as float64).
    intrinsics : Intrinsics
        The camera; its size must be (W, H).
    background : (H, W) uint16, optional
        A frame of the empty scene, millimetres.
    joints : (T, 20, 3) float, optional
        Ground-truth joint positions (stored as float32), metres, camera frame, in the
        order of :data:`depthpose.skeleton.JOINT_NAMES`; NaN marks an unknown joint.
    meta : dict
        JSON-serialisable description: camera preset, sensor settings, motion source,
        actor, licence, ...

    Indexing gives :class:`Frame` objects: ``rec[0]``, ``rec[-1]``, ``for frame in rec``.
    """

    depth: np.ndarray
    timestamps: np.ndarray
    intrinsics: Intrinsics
    background: np.ndarray | None = None
    joints: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        depth = np.asarray(self.depth)
        if depth.dtype != np.uint16 or depth.ndim != 3 or min(depth.shape) < 1:
            raise RecordingError(
                f"`depth` must be (T, H, W) uint16 millimetres with T >= 1, got {depth.shape} {depth.dtype}"
            )
        n, height, width = depth.shape
        timestamps = np.asarray(self.timestamps)
        if not np.issubdtype(timestamps.dtype, np.number) or timestamps.shape != (n,):
            raise RecordingError(f"`timestamps` must be ({n},) seconds, got {timestamps.shape} {timestamps.dtype}")
        timestamps = timestamps.astype(np.float64)
        if not np.all(np.isfinite(timestamps)):
            raise RecordingError("`timestamps` must be finite")
        if n > 1 and not np.all(np.diff(timestamps) > 0):
            k = int(np.flatnonzero(np.diff(timestamps) <= 0)[0])
            raise RecordingError(
                f"`timestamps` must increase: frame {k + 1} at {timestamps[k + 1]} s follows {timestamps[k]} s"
            )
        if not isinstance(self.intrinsics, Intrinsics):
            raise RecordingError(f"`intrinsics` must be an Intrinsics, got {type(self.intrinsics).__name__}")
        if self.intrinsics.shape != (height, width):
            raise RecordingError(
                f"`intrinsics` are for {self.intrinsics.width}x{self.intrinsics.height} "
                f"images, the depth is {width}x{height}"
            )
        background = self.background
        if background is not None:
            background = np.asarray(background)
            if background.dtype != np.uint16 or background.shape != (height, width):
                raise RecordingError(
                    f"`background` must be ({height}, {width}) uint16, got {background.shape} {background.dtype}"
                )
        joints = self.joints
        if joints is not None:
            joints = np.asarray(joints)
            if not np.issubdtype(joints.dtype, np.floating) or joints.shape != (n, N_JOINTS, 3):
                raise RecordingError(
                    f"`joints` must be ({n}, {N_JOINTS}, 3) float metres, got {joints.shape} {joints.dtype}"
                )
            joints = joints.astype(np.float32)
        if not isinstance(self.meta, dict):
            raise RecordingError(f"`meta` must be a dict, got {type(self.meta).__name__}")
        try:
            json.dumps(self.meta, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise RecordingError(
                f"`meta` must be JSON-serialisable (standard JSON, no NaN or infinity): {exc}"
            ) from None
        object.__setattr__(self, "depth", depth)
        object.__setattr__(self, "timestamps", timestamps)
        object.__setattr__(self, "background", background)
        object.__setattr__(self, "joints", joints)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the frames."""
        return self.depth.shape[1:]

    @property
    def has_joints(self) -> bool:
        return self.joints is not None

    def __len__(self) -> int:
        return self.depth.shape[0]

    def __getitem__(self, index: int) -> Frame:
        n = len(self)
        if not isinstance(index, (int, np.integer)):
            raise TypeError(f"frames are indexed by int, got {type(index).__name__}")
        if not -n <= index < n:
            raise IndexError(f"frame {index} out of range: the recording has {n} frames (0..{n - 1})")
        k = int(index) % n
        return Frame(k, float(self.timestamps[k]), self.depth[k], None if self.joints is None else self.joints[k])

    def __iter__(self) -> Iterator[Frame]:
        return (self[k] for k in range(len(self)))

    def save(self, path: str | os.PathLike) -> Path:
        """Write the recording to ``path`` exactly (no suffix added), atomically.

        The archive is ``numpy.savez_compressed`` (zip/deflate): depth images with large
        empty or constant areas shrink several-fold.  Returns the path.
        """
        path = Path(path)
        arrays: dict[str, Any] = {
            "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
            "depth": self.depth,
            "timestamps": self.timestamps,
            "intrinsics": self.intrinsics.as_array(),
            "meta": np.array(json.dumps(self.meta, sort_keys=True, allow_nan=False)),
        }
        if self.background is not None:
            arrays["background"] = self.background
        if self.joints is not None:
            arrays["joints"] = self.joints
            arrays["joint_names"] = np.array(JOINT_NAMES)
        partial = path.with_name(path.name + ".partial")
        try:
            with open(partial, "wb") as handle:
                np.savez_compressed(handle, **arrays)
            os.replace(partial, path)
        except OSError as exc:
            partial.unlink(missing_ok=True)
            raise RecordingError(f"{path}: cannot write: {exc.strerror or exc}") from exc
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> Recording:
        """Read a recording; every problem raises :class:`RecordingError` naming the file.

        Checks: the file exists and is an ``.npz`` (zip) archive holding no pickled
        objects, the required keys are present, the format version is known, and every
        array has the dtype and shape of ``docs/recording-format.md``.
        """
        path = Path(path)
        if not path.is_file():
            raise RecordingError(f"{path}: no such file" if not path.exists() else f"{path}: not a file")
        if not zipfile.is_zipfile(path):
            raise RecordingError(f"{path}: not a recording (.npz archive expected, the file is not a zip)")
        try:
            with np.load(path, allow_pickle=False) as archive:
                arrays = {key: archive[key] for key in archive.files}
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
            raise RecordingError(f"{path}: cannot read the archive: {exc}") from None
        try:
            return cls._from_arrays(arrays)
        except RecordingError as exc:
            raise RecordingError(f"{path}: {exc}") from None

    @classmethod
    def _from_arrays(cls, arrays: dict[str, np.ndarray]) -> Recording:
        missing = [key for key in _REQUIRED if key not in arrays]
        if missing:
            raise RecordingError(f"missing {', '.join(missing)} (has {', '.join(sorted(arrays)) or 'nothing'})")
        version = arrays["format_version"]
        if version.shape != () or not np.issubdtype(version.dtype, np.integer):
            raise RecordingError(f"format_version must be an integer, got {version.shape} {version.dtype}")
        if int(version) != FORMAT_VERSION:
            raise RecordingError(
                f"unknown format version {int(version)} (this depthpose reads version {FORMAT_VERSION})"
            )
        for key, dtype in (
            ("depth", np.uint16),
            ("timestamps", np.float64),
            ("intrinsics", np.float64),
            ("background", np.uint16),
            ("joints", np.float32),
        ):
            if key in arrays and arrays[key].dtype != dtype:
                raise RecordingError(f"{key} must be {np.dtype(dtype)}, got {arrays[key].dtype}")
        depth = arrays["depth"]
        if depth.ndim != 3:
            raise RecordingError(f"depth must be (T, H, W), got shape {depth.shape}")
        if arrays["intrinsics"].shape != (4,):
            raise RecordingError(f"intrinsics must be (4,) fx, fy, cx, cy, got shape {arrays['intrinsics'].shape}")
        try:
            intrinsics = Intrinsics.from_array(arrays["intrinsics"], width=depth.shape[2], height=depth.shape[1])
        except ValueError as exc:
            raise RecordingError(f"intrinsics: {exc}") from None
        meta_text = arrays["meta"]
        if meta_text.shape != () or meta_text.dtype.kind != "U":
            raise RecordingError(f"meta must be a JSON string, got {meta_text.shape} {meta_text.dtype}")
        try:
            meta = json.loads(str(meta_text))
        except json.JSONDecodeError as exc:
            raise RecordingError(f"meta is not valid JSON: {exc}") from None
        if not isinstance(meta, dict):
            raise RecordingError(f"meta must be a JSON object, got {type(meta).__name__}")
        joints = arrays.get("joints")
        names = arrays.get("joint_names")
        if (joints is None) != (names is None):
            raise RecordingError(
                "joints and joint_names go together; the file has only "
                + ("joints" if names is None else "joint_names")
            )
        if names is not None and tuple(str(n) for n in np.atleast_1d(names)) != JOINT_NAMES:
            raise RecordingError(
                f"joint_names must be depthpose.skeleton.JOINT_NAMES "
                f"({', '.join(JOINT_NAMES[:3])}, ...), got {list(np.atleast_1d(names))}"
            )
        for key in sorted(set(arrays) - set(_REQUIRED) - {"background", "joints", "joint_names"}):
            log.debug("ignoring unknown array %r", key)
        return cls(
            depth=depth,
            timestamps=arrays["timestamps"],
            intrinsics=intrinsics,
            background=arrays.get("background"),
            joints=joints,
            meta=meta,
        )
