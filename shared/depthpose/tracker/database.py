"""The pose database: normalised mocap poses indexed by their end effectors (paper Sect. 2).

A database is built once per body model from retargeted motion capture
(:mod:`depthpose.tracker.database_build`):

1. every input pose is *normalised* (:func:`depthpose.tracker.normalise.normalise_pose`): the
   root (HipCenter) moves to the origin and the pose turns about the vertical axis until the
   body faces the camera (faces -Z in the camera frame: +Y up, +Z away from the camera, +X to
   the camera's left);
2. a *greedy truncated sampling* (:func:`depthpose.tracker.sampling.greedy_sample`) keeps a
   subset whose poses are pairwise at least ``threshold`` apart and cover every input pose
   within ``threshold``;
3. each kept pose gets its feature vector, the five end effectors (left hand, right hand,
   left foot, right foot, head) relative to the root, stacked to 15 numbers
   (:class:`PoseDatabase`); the lookup scans them (:func:`depthpose.tracker.lookup.nearest_poses`:
   exhaustive, faster here than a kd-tree in 15-D).

Pose distance (paper Sect. 2, :func:`depthpose.tracker.sampling.pose_distance`) is the average
Euclidean distance of corresponding joints.  This module holds :class:`PoseDatabase` and its
file format (:meth:`PoseDatabase.save`, :meth:`PoseDatabase.load`).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from depthpose.skeleton import END_EFFECTOR_INDEX, N_JOINTS

log = logging.getLogger(__name__)

#: Version of the ``.npz`` layout written by :meth:`PoseDatabase.save`; bumped on every change.
FORMAT_VERSION = 1


class DatabaseFormatError(ValueError):
    """A pose database file that is not a valid database of this format version."""


# ---------------------------------------------------------------------------------------
# The database
# ---------------------------------------------------------------------------------------


def end_effector_features(joints: NDArray) -> NDArray[np.float32]:
    """The 15-D feature vectors of normalised poses (paper Sect. 2).

    Parameters
    ----------
    joints : (..., 20, 3) float
        Normalised joints (root at the origin, so positions are relative to the root).

    Returns
    -------
    features : (..., 15) float32
        Left hand, right hand, left foot, right foot, head (:data:`depthpose.skeleton.END_EFFECTORS`).
    """
    joints = np.asarray(joints)
    rel = joints[..., END_EFFECTOR_INDEX, :] - joints[..., :1, :]
    return rel.reshape(joints.shape[:-2] + (15,)).astype(np.float32)


def rest_joints_hash(rest_joints: NDArray) -> str:
    """A short fingerprint of a body model's rest joints (their float32 values)."""
    rest = np.ascontiguousarray(rest_joints, dtype="<f4") + np.float32(0.0)  # + 0: no -0.0
    return hashlib.sha256(rest.tobytes()).hexdigest()[:16]


#: Rest joints within this distance (metres) of a database's count as the same body.
REST_JOINTS_TOLERANCE_M = 5e-4


_ARRAYS = ("joints", "rotations", "clip_index", "frame_index", "rest_joints")


@dataclass(frozen=True, eq=False)
class PoseDatabase:
    """Normalised poses with their end-effector features (paper Sect. 2).

    Attributes
    ----------
    joints : (n, 20, 3) float32
        Normalised joint positions (root at the origin, facing -Z).
    rotations : (n, 20, 3, 3) float32
        The poses' rotations; ``rotations[:, 0]`` the normalised root orientation, so forward
        kinematics of ``rest_joints`` with the root at the origin gives ``joints``.
    clip_index, frame_index : (n,) int32
        Provenance: index into ``clips`` and frame of that clip (at ``fps``).
    clips : tuple of str
        The input clips.
    threshold : float
        The sampling threshold, metres.
    fps : float
        Frame rate the clips were sampled at before the greedy sampling.
    body_model : str
        Name of the body model whose proportions the poses have.
    rest_joints : (20, 3) float32
        That body model's rest joints.
    inputs_key : str
        Fingerprint of the build inputs (used by the database cache), or "".
    n_input_frames : int
        Number of frames the poses were sampled from.
    features : (n, 15) float32
        Derived: :func:`end_effector_features` of ``joints``.
    mean_end_effectors : (5, 3) float64
        Derived: the mean of ``features``, a typical labelling of the end effectors.
    """

    joints: NDArray[np.float32]
    rotations: NDArray[np.float32]
    clip_index: NDArray[np.int32]
    frame_index: NDArray[np.int32]
    clips: tuple[str, ...]
    threshold: float
    fps: float
    body_model: str
    rest_joints: NDArray[np.float32]
    inputs_key: str = ""
    n_input_frames: int = 0
    features: NDArray[np.float32] = field(init=False, repr=False)
    mean_end_effectors: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = len(self.joints)
        expected = {
            "joints": (n, N_JOINTS, 3),
            "rotations": (n, N_JOINTS, 3, 3),
            "clip_index": (n,),
            "frame_index": (n,),
            "rest_joints": (N_JOINTS, 3),
        }
        dtypes = {
            "joints": np.float32,
            "rotations": np.float32,
            "clip_index": np.int32,
            "frame_index": np.int32,
            "rest_joints": np.float32,
        }
        for name in _ARRAYS:
            value = np.ascontiguousarray(getattr(self, name), dtype=dtypes[name])
            if value.shape != expected[name]:
                raise ValueError(f"`{name}` must be {expected[name]}, got {value.shape}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if n == 0:
            raise ValueError("a pose database needs at least one pose, got 0")
        object.__setattr__(self, "clips", tuple(str(c) for c in self.clips))
        if n and not (0 <= self.clip_index.min() and self.clip_index.max() < len(self.clips)):
            raise ValueError(
                f"`clip_index` must index the {len(self.clips)} clips, "
                f"got values in [{self.clip_index.min()}, {self.clip_index.max()}]"
            )
        features = end_effector_features(self.joints)
        features.setflags(write=False)
        object.__setattr__(self, "features", features)
        object.__setattr__(self, "mean_end_effectors", features.mean(axis=0, dtype=np.float64).reshape(5, 3))

    def __len__(self) -> int:
        return len(self.joints)

    @property
    def rest_joints_hash(self) -> str:
        """:func:`rest_joints_hash` of the body model the database was built for."""
        return rest_joints_hash(self.rest_joints)

    def provenance(self, index: int) -> tuple[str, int]:
        """(clip name, frame index) of pose ``index``."""
        return self.clips[self.clip_index[index]], int(self.frame_index[index])

    def check_body_model(self, rest_joints: NDArray, *, strict: bool = True) -> bool:
        """Whether the database was built for a body with these rest joints.

        A database holds one body's proportions; looking poses up for another body gives
        joints that do not fit it. Joints within :data:`REST_JOINTS_TOLERANCE_M` count as
        equal. With ``strict`` a mismatch raises ``ValueError``, otherwise it logs a warning
        and returns False.
        """
        rest_joints = np.asarray(rest_joints, dtype=np.float64)
        if rest_joints.shape != (N_JOINTS, 3):
            raise ValueError(f"`rest_joints` must be ({N_JOINTS}, 3), got {rest_joints.shape}")
        worst = float(np.linalg.norm(rest_joints - self.rest_joints, axis=1).max())
        if worst <= REST_JOINTS_TOLERANCE_M:
            return True
        message = (
            f"pose database built for body model {self.body_model!r} "
            f"(rest joints {self.rest_joints_hash}), used with rest joints "
            f"{rest_joints_hash(rest_joints)} (a joint {worst * 100:.1f} cm away): "
            "rebuild it for this body"
        )
        if strict:
            raise ValueError(message)
        log.warning(message)
        return False

    def save(self, path: str | Path) -> Path:
        """Write the database as an uncompressed ``.npz`` (no pickled objects); returns the path.

        The derived features are not stored; :meth:`load` computes them again.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "format_version": FORMAT_VERSION,
            "clips": list(self.clips),
            "threshold": float(self.threshold),
            "fps": float(self.fps),
            "body_model": self.body_model,
            "rest_joints_hash": self.rest_joints_hash,
            "inputs_key": self.inputs_key,
            "n_input_frames": int(self.n_input_frames),
        }
        # A unique temporary file, then a rename: readers never see a half-written file and
        # two processes building the same database at once do not mix their bytes.
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as fh:  # an open file: np.savez adds no ".npz" suffix
                np.savez(fh, meta=np.array(json.dumps(meta)), **{name: getattr(self, name) for name in _ARRAYS})
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path

    @classmethod
    def load(cls, path: str | Path) -> PoseDatabase:
        """Read a database written by :meth:`save`.

        Raises
        ------
        FileNotFoundError
            No file at ``path``.
        DatabaseFormatError
            The file is not a pose database, is damaged, or has another format version.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no pose database at {path}")
        try:
            with np.load(path, allow_pickle=False) as npz:
                meta = json.loads(str(npz["meta"]))
                version = meta.get("format_version")
                if version != FORMAT_VERSION:
                    raise DatabaseFormatError(
                        f"pose database {path} has format version {version!r}, this depthpose "
                        f"reads version {FORMAT_VERSION}: rebuild it with `depthpose db build`"
                    )
                arrays = {name: npz[name] for name in _ARRAYS}
            db = cls(
                clips=tuple(meta["clips"]),
                threshold=float(meta["threshold"]),
                fps=float(meta["fps"]),
                body_model=str(meta["body_model"]),
                inputs_key=str(meta["inputs_key"]),
                n_input_frames=int(meta["n_input_frames"]),
                **arrays,
            )
        except DatabaseFormatError:
            raise
        except (KeyError, ValueError, TypeError, OSError, zipfile.BadZipFile, EOFError) as exc:
            raise DatabaseFormatError(f"{path} is not a readable pose database: {exc}") from exc
        if db.rest_joints_hash != meta["rest_joints_hash"]:
            raise DatabaseFormatError(f"{path} is damaged: its rest joints do not match their hash")
        return db
