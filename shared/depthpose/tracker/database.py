"""The pose database: normalised mocap poses indexed by their end effectors (paper Sect. 2).

A database is built once per body model from retargeted motion capture:

1. every input pose is *normalised* (:func:`depthpose.tracker.normalise.normalise_pose`): the
   root (HipCenter) moves to the origin and the pose turns about the vertical axis until the
   body faces the camera (faces -Z in the camera frame: +Y up, +Z away from the camera, +X to
   the camera's left);
2. a *greedy truncated sampling* (:func:`depthpose.tracker.sampling.greedy_sample`) keeps a
   subset whose poses are pairwise at least ``threshold`` apart and cover every input pose
   within ``threshold``;
3. each kept pose gets its feature vector, the five end effectors (left hand, right hand,
   left foot, right foot, head) relative to the root, stacked to 15 numbers, indexed by a
   kd-tree (:class:`PoseDatabase`).

Pose distance (paper Sect. 2, :func:`depthpose.tracker.sampling.pose_distance`) is the average
Euclidean distance of corresponding joints.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from depthpose.motion import asf as motion_asf
from depthpose.motion import clip as motion_clip
from depthpose.motion import files as motion_files
from depthpose.motion import retarget as motion_retarget
from depthpose.paths import cache_dir, resolve_data_dir
from depthpose.skeleton import END_EFFECTOR_INDEX, N_JOINTS
from depthpose.tracker.normalise import check_joints, normalise_pose
from depthpose.tracker.sampling import greedy_sample, nearest_poses

if TYPE_CHECKING:
    from depthpose.body import BodyModel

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
    rest = np.ascontiguousarray(rest_joints, dtype="<f4") + np.float32(0.0)   # + 0: no -0.0
    return hashlib.sha256(rest.tobytes()).hexdigest()[:16]


#: Rest joints within this distance (metres) of a database's count as the same body.
REST_JOINTS_TOLERANCE_M = 5e-4


# kd-tree construction, measured on the lookup along the held-out clips (median per frame,
# K = 10): compact nodes matter (no compact nodes: up to 1.5x slower at N = 20k-40k); the
# median split (balanced_tree) is as fast as sliding midpoint at the default N = 7.8k
# (0.29-0.35 vs 0.34-0.37 ms over two runs) and ~15 % slower at N = 40k, building in 2.4 ms.
_TREE_OPTIONS = {"balanced_tree": True, "compact_nodes": True}

_ARRAYS = ("joints", "rotations", "clip_index", "frame_index", "rest_joints")


@dataclass(frozen=True, eq=False)
class PoseDatabase:
    """Normalised poses with their end-effector features and a kd-tree (paper Sect. 2).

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
    tree : scipy.spatial.cKDTree
        Derived: kd-tree on ``features``.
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
    tree: cKDTree = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = len(self.joints)
        expected = {"joints": (n, N_JOINTS, 3), "rotations": (n, N_JOINTS, 3, 3),
                    "clip_index": (n,), "frame_index": (n,), "rest_joints": (N_JOINTS, 3)}
        dtypes = {"joints": np.float32, "rotations": np.float32, "clip_index": np.int32,
                  "frame_index": np.int32, "rest_joints": np.float32}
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
            raise ValueError(f"`clip_index` must index the {len(self.clips)} clips, "
                             f"got values in [{self.clip_index.min()}, {self.clip_index.max()}]")
        features = end_effector_features(self.joints)
        features.setflags(write=False)
        object.__setattr__(self, "features", features)
        object.__setattr__(self, "mean_end_effectors", features.mean(axis=0, dtype=np.float64).reshape(5, 3))
        object.__setattr__(self, "tree", cKDTree(features, **_TREE_OPTIONS))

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
        message = (f"pose database built for body model {self.body_model!r} "
                   f"(rest joints {self.rest_joints_hash}), used with rest joints "
                   f"{rest_joints_hash(rest_joints)} (a joint {worst * 100:.1f} cm away): "
                   "rebuild it for this body")
        if strict:
            raise ValueError(message)
        log.warning(message)
        return False

    def save(self, path: str | Path) -> Path:
        """Write the database as an uncompressed ``.npz`` (no pickled objects); returns the path.

        The kd-tree is not stored; :meth:`load` rebuilds it.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"format_version": FORMAT_VERSION, "clips": list(self.clips),
                "threshold": float(self.threshold), "fps": float(self.fps),
                "body_model": self.body_model, "rest_joints_hash": self.rest_joints_hash,
                "inputs_key": self.inputs_key, "n_input_frames": int(self.n_input_frames)}
        # A unique temporary file, then a rename: readers never see a half-written file and
        # two processes building the same database at once do not mix their bytes.
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as fh:    # an open file: np.savez adds no ".npz" suffix
                np.savez(fh, meta=np.array(json.dumps(meta)),
                         **{name: getattr(self, name) for name in _ARRAYS})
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
                        f"reads version {FORMAT_VERSION}: rebuild it with `depthpose db build`")
                arrays = {name: npz[name] for name in _ARRAYS}
            db = cls(clips=tuple(meta["clips"]), threshold=float(meta["threshold"]),
                     fps=float(meta["fps"]), body_model=str(meta["body_model"]),
                     inputs_key=str(meta["inputs_key"]), n_input_frames=int(meta["n_input_frames"]),
                     **arrays)
        except DatabaseFormatError:
            raise
        except (KeyError, ValueError, TypeError, OSError, zipfile.BadZipFile, EOFError) as exc:
            raise DatabaseFormatError(f"{path} is not a readable pose database: {exc}") from exc
        if db.rest_joints_hash != meta["rest_joints_hash"]:
            raise DatabaseFormatError(f"{path} is damaged: its rest joints do not match their hash")
        return db


def build_database(joints: NDArray, rotations: NDArray, root_positions: NDArray, *,
                   clip_index: NDArray, frame_index: NDArray, clips: tuple[str, ...],
                   rest_joints: NDArray, body_model: str, threshold: float, fps: float,
                   inputs_key: str = "",
                   progress: Callable[[int, float], None] | None = None) -> PoseDatabase:
    """Normalise poses, keep a greedy truncated sample and index it (paper Sect. 2).

    Parameters
    ----------
    joints : (n, 20, 3) float
        Joint positions of all input frames (forward kinematics of the rotations).
    rotations : (n, 20, 3, 3) float
        Root orientation and local bone rotations of the same frames.
    root_positions : (n, 3) float
        Root positions of the same frames.
    clip_index, frame_index : (n,) int
        Provenance of every frame.
    clips, rest_joints, body_model, threshold, fps, inputs_key
        As in :class:`PoseDatabase`.
    progress : callable, optional
        Passed to :func:`greedy_sample`.
    """
    norm_joints, norm_rotations = normalise_pose(root_positions, rotations, joints)
    keep = greedy_sample(norm_joints, threshold=threshold, progress=progress)
    return PoseDatabase(joints=norm_joints[keep], rotations=norm_rotations[keep],
                        clip_index=np.asarray(clip_index)[keep],
                        frame_index=np.asarray(frame_index)[keep], clips=tuple(clips),
                        threshold=float(threshold), fps=float(fps), body_model=body_model,
                        rest_joints=rest_joints, inputs_key=inputs_key, n_input_frames=len(norm_joints))


# ---------------------------------------------------------------------------------------
# Building from the CMU clips; the default database
# ---------------------------------------------------------------------------------------

#: Clips held out of the default database, for evaluation (descriptions from the CMU index,
#: checked on the motion). Each kind of motion keeps a sibling in the database except the
#: punches, which test poses the database has not seen; the data has no kicks, the jumps are
#: its fast leg motions. 7,296 of the 77,754 frames (at 120 fps).
EVALUATION_CLIPS: tuple[str, ...] = (
    "01_01",   # playground: forward jumps, turn around (subject 1; 23 s, 3 m travelled)
    "02_01",   # walk (subject 2; 3 s; 02_02 walk stays in)
    "02_04",   # jump, balance (crouch and jump in place, the root rises 0.5 m; hands to 3.4 m/s)
    "02_05",   # punch/strike (15 s of fast arm motion; nothing like it stays in)
    "02_08",   # swordplay (12 s of arm motion, lunges; 02_07 and 02_09 stay in)
    "03_02",   # walk on uneven terrain (subject 3; 3 s, steps up; 03_01, 03_03, 03_04 stay in)
)

#: Frame rate the clips are resampled to before sampling. CMU is 120 fps; at 30 fps the
#: sampling is ~4x faster (7 vs 33 s at 0.02 m) and keeps ~10 % fewer poses, and the
#: held-out coverage error changes by <= 0.02 cm (6.60 vs 6.58 cm at 0.02 m, 6.72 vs 6.70 at
#: 0.03, 7.01 vs 7.00 at 0.05).
DEFAULT_FPS = 30.0

#: The default sampling threshold, metres. The paper's 0.18 m keeps 84 poses of our 22
#: training clips (17,625 frames at 30 fps). Measured (training = all clips but
#: EVALUATION_CLIPS; coverage = mean distance of each held-out pose, 30 fps, to its nearest
#: database pose, ``depthpose db info DB --coverage``; lookup = mean pose error of the lookup
#: alone run along the held-out clips from their true end effectors, shuffled, + 3 cm noise,
#: K = 10, lambda = 0.5, with its median time per frame):
#:
#: ========= ======= ============== ============ ==========
#: threshold  poses   coverage (cm)  lookup (cm)  time (ms)
#: ========= ======= ============== ============ ==========
#: 0.18          84   10.99          -            -
#: 0.10         527    8.77          -            -
#: 0.07       1,225    7.63          -            -
#: 0.05       2,318    7.01          8.14         0.19
#: 0.03       5,044    6.72          7.69         0.26
#: 0.02       7,801    6.60          7.49         0.27
#: 0.015     10,616    6.57          7.45         0.40
#: 0.01      14,414    6.53          -            -
#: ========= ======= ============== ============ ==========
#:
#: Coverage levels off near 6.5 cm (held-out poses unlike any training pose, the punches and
#: swordplay worst at ~8 cm); at 0.02 m it is within 0.1 cm of that, and the lookup stops
#: improving.
DEFAULT_THRESHOLD_M = 0.02

_CMU_DIR = "cmu-asfamc"


def database_clips(data_dir: str | Path | None = None, *, clips: Sequence[str] | None = None,
                   exclude: Sequence[str] = EVALUATION_CLIPS) -> list[str]:
    """The CMU clip names a database is built from: ``clips`` (default all found) minus ``exclude``.

    Raises
    ------
    FileNotFoundError
        No CMU clips in the data directory.
    ValueError
        A name in ``clips`` or ``exclude`` that is not a clip of the data directory.
    """
    folder = resolve_data_dir(data_dir) / _CMU_DIR
    found = motion_files.cmu_clip_names(data_dir)
    if not found:
        raise FileNotFoundError(f"no CMU clips (*.amc) in {folder}; run `depthpose data check` "
                                "or pass --data DIR")
    for label, names in (("clips", clips or ()), ("exclude", exclude)):
        unknown = sorted(set(names) - set(found))
        if unknown:
            raise ValueError(f"`{label}`: unknown clip(s) {', '.join(unknown)} in {folder} "
                             f"(there: {found[0]} ... {found[-1]}, {len(found)} clips)")
    chosen = [c for c in (found if clips is None else list(dict.fromkeys(clips))) if c not in set(exclude)]
    if not chosen:
        raise ValueError("no clips left to build a database from (all excluded)")
    return chosen


def inputs_key(data_dir: str | Path | None, clips: Sequence[str], *, rest_joints: NDArray,
               threshold: float, fps: float) -> str:
    """Fingerprint of everything a database build depends on.

    The clip files (name, size, modification time), the body's rest joints, the threshold
    and frame rate, the format version and the source of the code that turns clips into
    database poses (motion loading, retargeting, this module).
    """
    folder = resolve_data_dir(data_dir) / _CMU_DIR
    h = hashlib.sha256(f"pose-db-{FORMAT_VERSION} {threshold!r} {fps!r} "
                       f"{rest_joints_hash(rest_joints)}".encode())
    for module in (motion_asf, motion_clip, motion_files, motion_retarget):
        h.update(Path(module.__file__).read_bytes())
    h.update(Path(__file__).read_bytes())
    for name in clips:
        for path in (folder / f"{name}.amc", folder / f"{name.split('_')[0]}.asf"):
            st = path.stat()
            h.update(f"{path.name} {st.st_size} {st.st_mtime_ns}".encode())
    return h.hexdigest()[:20]


def load_clip_poses(clips: Sequence[str], rest_joints: NDArray, *, data_dir: str | Path | None = None,
                    fps: float = DEFAULT_FPS,
                    progress: Callable[[str, int], None] | None = None) -> dict[str, NDArray]:
    """Retarget CMU clips onto a body and stack their frames.

    Parameters
    ----------
    clips : sequence of str
        CMU clip names (``02_01``).
    rest_joints : (20, 3) float
        The body's rest joints.
    data_dir : path, optional
    fps : float
        Frame rate to resample the clips to.
    progress : callable, optional
        Called as ``progress(clip, n_frames)`` after each clip.

    Returns
    -------
    dict
        ``joints (n, 20, 3)``, ``rotations (n, 20, 3, 3)``, ``root_positions (n, 3)``,
        ``clip_index (n,)`` (into ``clips``), ``frame_index (n,)`` (at ``fps``).
    """
    parts: dict[str, list[NDArray]] = {k: [] for k in ("joints", "rotations", "root_positions",
                                                      "clip_index", "frame_index")}
    for i, name in enumerate(clips):
        motion = motion_files.load_motion(name, rest_joints, data_dir=data_dir, fps=fps)
        parts["joints"].append(motion.joint_positions(rest_joints))
        parts["rotations"].append(motion.rotations)
        parts["root_positions"].append(motion.root_position)
        parts["clip_index"].append(np.full(motion.n_frames, i, dtype=np.int32))
        parts["frame_index"].append(np.arange(motion.n_frames, dtype=np.int32))
        if progress is not None:
            progress(name, motion.n_frames)
    return {k: np.concatenate(v) for k, v in parts.items()}


def build_database_from_clips(clips: Sequence[str], body: BodyModel, *,
                              data_dir: str | Path | None = None,
                              threshold: float = DEFAULT_THRESHOLD_M, fps: float = DEFAULT_FPS,
                              load_progress: Callable[[str, int], None] | None = None,
                              sample_progress: Callable[[int, float], None] | None = None
                              ) -> PoseDatabase:
    """The pose database of CMU clips for one body model (paper Sect. 2).

    Loads and retargets the clips (:func:`load_clip_poses`), then :func:`build_database`.
    """
    key = inputs_key(data_dir, clips, rest_joints=body.rest_joints, threshold=threshold, fps=fps)
    poses = load_clip_poses(clips, body.rest_joints, data_dir=data_dir, fps=fps, progress=load_progress)
    return build_database(poses["joints"], poses["rotations"], poses["root_positions"],
                          clip_index=poses["clip_index"], frame_index=poses["frame_index"],
                          clips=tuple(clips), rest_joints=body.rest_joints, body_model=body.name,
                          threshold=threshold, fps=fps, inputs_key=key, progress=sample_progress)


def coverage_error(db: PoseDatabase, clips: Sequence[str], *,
                   data_dir: str | Path | None = None) -> dict[str, NDArray[np.float64]]:
    """Per clip, the distance of each of its poses to the nearest database pose, metres.

    The clips are retargeted onto the database's rest joints and resampled at its frame rate,
    then normalised like the database poses (:func:`nearest_poses`).
    """
    poses = load_clip_poses(clips, db.rest_joints, data_dir=data_dir, fps=db.fps)
    joints, _ = normalise_pose(poses["root_positions"], poses["rotations"], poses["joints"])
    dist, _ = nearest_poses(db.joints, joints)
    return {name: dist[poses["clip_index"] == i] for i, name in enumerate(clips)}


def default_database_path(body_name: str = "male1591") -> Path:
    """Where the default database of a body model is cached: ``<cache>/pose-db/<body>.npz``."""
    return cache_dir() / "pose-db" / f"{body_name.replace(os.sep, '_')}.npz"


def load_or_build_default_database(body: BodyModel, *, data_dir: str | Path | None = None,
                                   load_progress: Callable[[str, int], None] | None = None,
                                   sample_progress: Callable[[int, float], None] | None = None
                                   ) -> PoseDatabase:
    """The default pose database of ``body``: cached, (re)built when its inputs change.

    Default inputs: every CMU clip of the data directory but :data:`EVALUATION_CLIPS`, at
    :data:`DEFAULT_FPS`, sampled at :data:`DEFAULT_THRESHOLD_M`. The database lives at
    :func:`default_database_path`; it is rebuilt (about half a minute) when it is missing,
    unreadable, or was built from other inputs (:func:`inputs_key`), e.g. by
    ``depthpose db build`` with other options.
    """
    clips = database_clips(data_dir)
    key = inputs_key(data_dir, clips, rest_joints=body.rest_joints,
                     threshold=DEFAULT_THRESHOLD_M, fps=DEFAULT_FPS)
    path = default_database_path(body.name)
    if path.is_file():
        try:
            db = PoseDatabase.load(path)
            if db.inputs_key == key:
                return db
            log.info("default pose database %s was built from other inputs; rebuilding", path)
        except DatabaseFormatError as exc:
            log.warning("%s; rebuilding", exc)
    log.info("building the default pose database for %s from %d clips", body.name, len(clips))
    db = build_database_from_clips(clips, body, data_dir=data_dir, threshold=DEFAULT_THRESHOLD_M,
                                   fps=DEFAULT_FPS, load_progress=load_progress,
                                   sample_progress=sample_progress)
    db.save(path)
    return db
