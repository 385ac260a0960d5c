"""Depth recordings: one versioned ``.npz`` format for simulated and real sequences.

The format is specified in ``docs/recording-format.md``.  In short, arrays in a
``numpy.savez_compressed`` archive, readable without pickle:

====================  ==================  ==================================================
key                   dtype, shape        meaning
====================  ==================  ==================================================
``format_version``    int, ()             1, or 2 with ``people_*`` (:data:`FORMAT_VERSION`)
``depth``             uint16 (T,H,W)      millimetres, 0 = no reading
``timestamps``        float64 (T,)        seconds, strictly increasing
``intrinsics``        float64 (4,)        fx, fy, cx, cy in pixels (the size is the depth's)
``meta``              str, ()             JSON object: camera, sensor, motion source, licence, ...
``background``        uint16 (H,W)        optional: the empty scene, for background subtraction
``joints``            float32 (T,20,3)    optional ground truth, metres, camera frame
``joint_names``       str (20,)           with ``joints``: :data:`depthpose.skeleton.JOINT_NAMES`
``people_joints``     float32 (T,P,20,3)  version 2: ground truth per person (``joints``: the first's)
``people_visible``    float32 (T,P)       version 2: each person's visible share, NaN = unknown
``people_names``      str (P,)            version 2: a label per person (the actor's mesh)
====================  ==================  ==================================================

A recording with ground truth per person is written as version 2, one without as version 1
(what depthpose wrote before people came, issue 13), so that older readers keep reading
one-person files; both versions are read.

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

#: The newest version: written when a recording has ground truth per person (``people_*``),
#: else version 1, the one before people, so that older readers keep reading one-person files.
FORMAT_VERSION = 2
#: The versions this code reads.
READ_VERSIONS = (1, 2)
#: The arrays of version 2: ground truth per person; all or none of them.
PEOPLE_KEYS = ("people_joints", "people_visible", "people_names")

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
        order of :data:`depthpose.skeleton.JOINT_NAMES`; NaN marks an unknown joint.  With
        ``people_joints``, the first person's (taken from it when not given).
    meta : dict
        JSON-serialisable description: camera preset, sensor settings, motion source,
        actor, licence, ...
    people_joints : (T, P, 20, 3) float, optional
        Ground truth of each of P >= 1 people (stored as float32), as ``joints``.
    people_visible : (T, P) float, optional
        With ``people_joints``: the share of each person's surface seen in each frame (0-1;
        the simulator's: of the pixels the person would cover alone, those where it is the
        nearest surface), NaN where unknown.
    people_names : sequence of P str, optional
        With ``people_joints``: a non-empty label per person.

    Indexing gives :class:`Frame` objects: ``rec[0]``, ``rec[-1]``, ``for frame in rec``.
    """

    depth: np.ndarray
    timestamps: np.ndarray
    intrinsics: Intrinsics
    background: np.ndarray | None = None
    joints: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    people_joints: np.ndarray | None = None
    people_visible: np.ndarray | None = None
    people_names: tuple[str, ...] | None = None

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
        people = self._checked_people(n)
        if people is not None:
            first = people[0][:, 0]
            if joints is None:
                joints = first.copy()
            elif not np.array_equal(joints, first, equal_nan=True):
                raise RecordingError("`joints` must be the first person's, `people_joints[:, 0]`")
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
        for key, value in zip(PEOPLE_KEYS, people or (None,) * len(PEOPLE_KEYS)):
            object.__setattr__(self, key, value)

    def _checked_people(self, n: int) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]] | None:
        """The ``people_*`` fields checked and converted, or None without them."""
        given = [key for key in PEOPLE_KEYS if getattr(self, key) is not None]
        if not given:
            return None
        if len(given) < len(PEOPLE_KEYS):
            raise RecordingError(f"{', '.join(PEOPLE_KEYS)} go together; got only {', '.join(given)}")
        joints = np.asarray(self.people_joints)
        if not np.issubdtype(joints.dtype, np.floating) or joints.ndim != 4 or joints.shape[::2] != (n, N_JOINTS):
            raise RecordingError(
                f"`people_joints` must be ({n}, P, {N_JOINTS}, 3) float metres, got {joints.shape} {joints.dtype}"
            )
        people = joints.shape[1]
        if people < 1 or joints.shape[3] != 3:
            raise RecordingError(f"`people_joints` must be ({n}, P >= 1, {N_JOINTS}, 3), got {joints.shape}")
        visible = np.asarray(self.people_visible)
        if not np.issubdtype(visible.dtype, np.floating) or visible.shape != (n, people):
            raise RecordingError(
                f"`people_visible` must be ({n}, {people}) float shares, got {visible.shape} {visible.dtype}"
            )
        with np.errstate(invalid="ignore"):
            if np.any((visible < 0) | (visible > 1)):
                raise RecordingError("`people_visible` must be shares in [0, 1] (NaN: unknown)")
        names = self.people_names
        if not isinstance(names, (tuple, list)) or not all(isinstance(name, str) and name for name in names):
            raise RecordingError(f"`people_names` must be {people} non-empty strings, got {names!r}")
        names = tuple(names)
        if len(names) != people:
            raise RecordingError(f"`people_names` must name the {people} people, got {len(names)} names")
        return joints.astype(np.float32), visible.astype(np.float32), names

    @property
    def format_version(self) -> int:
        """The version :meth:`save` writes: 2 with ground truth per person, else 1."""
        return 2 if self.people_joints is not None else 1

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
            "format_version": np.array(self.format_version, dtype=np.int64),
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
        if self.people_joints is not None:
            arrays["people_joints"] = self.people_joints
            arrays["people_visible"] = self.people_visible
            arrays["people_names"] = np.array(self.people_names)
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
        if int(version) not in READ_VERSIONS:
            raise RecordingError(
                f"unknown format version {int(version)} (this depthpose reads versions "
                f"{', '.join(map(str, READ_VERSIONS))})"
            )
        people_keys = [key for key in PEOPLE_KEYS if key in arrays]
        if people_keys and int(version) < 2:
            raise RecordingError(f"{', '.join(people_keys)} need format version 2, the file says {int(version)}")
        for key, dtype in (
            ("depth", np.uint16),
            ("timestamps", np.float64),
            ("intrinsics", np.float64),
            ("background", np.uint16),
            ("joints", np.float32),
            ("people_joints", np.float32),
            ("people_visible", np.float32),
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
        names_of_people = arrays.get("people_names")
        if names_of_people is not None and (names_of_people.ndim != 1 or names_of_people.dtype.kind != "U"):
            raise RecordingError(
                f"people_names must be (P,) unicode strings, got {names_of_people.shape} {names_of_people.dtype}"
            )
        known = {"background", "joints", "joint_names", *PEOPLE_KEYS}
        for key in sorted(set(arrays) - set(_REQUIRED) - known):
            log.debug("ignoring unknown array %r", key)
        return cls(
            depth=depth,
            timestamps=arrays["timestamps"],
            intrinsics=intrinsics,
            background=arrays.get("background"),
            joints=joints,
            meta=meta,
            people_joints=arrays.get("people_joints"),
            people_visible=arrays.get("people_visible"),
            people_names=None if names_of_people is None else tuple(str(name) for name in names_of_people),
        )
