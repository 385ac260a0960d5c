"""Building pose databases (paper Sect. 2): from arrays of poses, from the CMU clips, the default one.

:func:`build_database` normalises the input poses
(:func:`depthpose.tracker.normalise.normalise_pose`), keeps a greedy truncated sample of
them (:func:`depthpose.tracker.sampling.greedy_sample`) and makes the
:class:`~depthpose.tracker.database.PoseDatabase`; :func:`build_database_from_clips` does so
for retargeted CMU clips; :func:`load_or_build_default_database` keeps the default database
of a body model (every clip but the evaluation split, :data:`EVALUATION_CLIPS`) in the cache
and rebuilds it when its inputs change.
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from depthpose.motion import asf as motion_asf
from depthpose.motion import bvh as motion_bvh
from depthpose.motion import clip as motion_clip
from depthpose.motion import files as motion_files
from depthpose.motion import retarget as motion_retarget
from depthpose.paths import cache_dir, resolve_data_dir
from depthpose.tracker import database as database_module
from depthpose.tracker import normalise as normalise_module
from depthpose.tracker import sampling as sampling_module
from depthpose.tracker.database import FORMAT_VERSION, DatabaseFormatError, PoseDatabase, rest_joints_hash
from depthpose.tracker.normalise import normalise_pose
from depthpose.tracker.sampling import greedy_sample, nearest_by_pose_distance

if TYPE_CHECKING:
    from depthpose.body import BodyModel

log = logging.getLogger(__name__)


def build_database(
    joints: NDArray,
    rotations: NDArray,
    root_positions: NDArray,
    *,
    clip_index: NDArray,
    frame_index: NDArray,
    clips: tuple[str, ...],
    rest_joints: NDArray,
    body_model: str,
    threshold: float,
    fps: float,
    inputs_key: str = "",
    progress: Callable[[int, float], None] | None = None,
) -> PoseDatabase:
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
    return PoseDatabase(
        joints=norm_joints[keep].astype(np.float32),
        rotations=norm_rotations[keep].astype(np.float32),
        clip_index=np.asarray(clip_index)[keep],
        frame_index=np.asarray(frame_index)[keep],
        clips=tuple(clips),
        threshold=float(threshold),
        fps=float(fps),
        body_model=body_model,
        rest_joints=rest_joints,
        inputs_key=inputs_key,
        n_input_frames=len(norm_joints),
    )


#: Clips held out of the default database, for evaluation (descriptions from the CMU index,
#: checked on the motion). Each kind of motion keeps a sibling in the database except the
#: punches, which test poses the database has not seen; the data has no kicks, the jumps are
#: its fast leg motions. 7,296 of the 77,754 frames (at 120 fps).
EVALUATION_CLIPS: tuple[str, ...] = (
    "01_01",  # playground: forward jumps, turn around (subject 1; 23 s, 3 m travelled)
    "02_01",  # walk (subject 2; 3 s; 02_02 walk stays in)
    "02_04",  # jump, balance (crouch and jump in place, the root rises 0.5 m; hands to 3.4 m/s)
    "02_05",  # punch/strike (15 s of fast arm motion; nothing like it stays in)
    "02_08",  # swordplay (12 s of arm motion, lunges; 02_07 and 02_09 stay in)
    "03_02",  # walk on uneven terrain (subject 3; 3 s, steps up; 03_01, 03_03, 03_04 stay in)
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


def database_clips(
    data_dir: str | Path | None = None, *, clips: Sequence[str] | None = None, exclude: Sequence[str] = EVALUATION_CLIPS
) -> list[str]:
    """The CMU clip names a database is built from: ``clips`` (default all found) minus ``exclude``.

    Raises
    ------
    FileNotFoundError
        No CMU clips in the data directory.
    ValueError
        A name in ``clips`` or ``exclude`` that is not a clip of the data directory.
    """
    root = resolve_data_dir(data_dir)
    folder = f"{root / motion_files.ASF_AMC_DIR} and {root / motion_files.BVH_DIR}"
    found = motion_files.cmu_clip_names(data_dir)
    if not found:
        raise FileNotFoundError(
            f"no CMU clips (*.amc, */*.bvh) in {folder}; run `depthpose data check` or pass --data DIR"
        )
    for label, names in (("clips", clips or ()), ("exclude", exclude)):
        unknown = sorted(set(names) - set(found))
        if unknown:
            raise ValueError(
                f"`{label}`: unknown clip(s) {', '.join(unknown)} in {folder} "
                f"(there: {found[0]} ... {found[-1]}, {len(found)} clips)"
            )
    chosen = [c for c in (found if clips is None else list(dict.fromkeys(clips))) if c not in set(exclude)]
    if not chosen:
        raise ValueError("no clips left to build a database from (all excluded)")
    return chosen


def inputs_key(
    data_dir: str | Path | None, clips: Sequence[str], *, rest_joints: NDArray, threshold: float, fps: float
) -> str:
    """Fingerprint of everything a database build depends on.

    The clip files (name, size, modification time), the body's rest joints, the threshold
    and frame rate, the format version and the source of the code that turns clips into
    database poses (motion loading, retargeting, normalisation, sampling, the database and
    this module).
    """
    h = hashlib.sha256(f"pose-db-{FORMAT_VERSION} {threshold!r} {fps!r} {rest_joints_hash(rest_joints)}".encode())
    for module in (
        motion_asf,
        motion_bvh,
        motion_clip,
        motion_files,
        motion_retarget,
        normalise_module,
        sampling_module,
        database_module,
    ):
        h.update(Path(str(module.__file__)).read_bytes())
    h.update(Path(__file__).read_bytes())
    for name in clips:
        motion, skeleton = motion_files.resolve_motion_file(name, data_dir)
        for path in (motion,) if skeleton is None else (motion, skeleton):
            st = path.stat()
            h.update(f"{path.name} {st.st_size} {st.st_mtime_ns}".encode())
    return h.hexdigest()[:20]


def load_clip_poses(
    clips: Sequence[str],
    rest_joints: NDArray,
    *,
    data_dir: str | Path | None = None,
    fps: float = DEFAULT_FPS,
    progress: Callable[[str, int], None] | None = None,
) -> dict[str, NDArray]:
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
    parts: dict[str, list[NDArray]] = {
        k: [] for k in ("joints", "rotations", "root_positions", "clip_index", "frame_index")
    }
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


def build_database_from_clips(
    clips: Sequence[str],
    body: BodyModel,
    *,
    data_dir: str | Path | None = None,
    threshold: float = DEFAULT_THRESHOLD_M,
    fps: float = DEFAULT_FPS,
    load_progress: Callable[[str, int], None] | None = None,
    sample_progress: Callable[[int, float], None] | None = None,
) -> PoseDatabase:
    """The pose database of CMU clips for one body model (paper Sect. 2).

    Loads and retargets the clips (:func:`load_clip_poses`), then :func:`build_database`.
    """
    key = inputs_key(data_dir, clips, rest_joints=body.rest_joints, threshold=threshold, fps=fps)
    poses = load_clip_poses(clips, body.rest_joints, data_dir=data_dir, fps=fps, progress=load_progress)
    return build_database(
        poses["joints"],
        poses["rotations"],
        poses["root_positions"],
        clip_index=poses["clip_index"],
        frame_index=poses["frame_index"],
        clips=tuple(clips),
        rest_joints=body.rest_joints,
        body_model=body.name,
        threshold=threshold,
        fps=fps,
        inputs_key=key,
        progress=sample_progress,
    )


def coverage_error(
    db: PoseDatabase, clips: Sequence[str], *, data_dir: str | Path | None = None
) -> dict[str, NDArray[np.float64]]:
    """Per clip, the distance of each of its poses to the nearest database pose, metres.

    The clips are retargeted onto the database's rest joints and resampled at its frame rate,
    then normalised like the database poses (:func:`~depthpose.tracker.sampling.nearest_by_pose_distance`).
    """
    poses = load_clip_poses(clips, db.rest_joints, data_dir=data_dir, fps=db.fps)
    joints, _ = normalise_pose(poses["root_positions"], poses["rotations"], poses["joints"])
    dist, _ = nearest_by_pose_distance(db.joints, joints)
    return {name: dist[poses["clip_index"] == i] for i, name in enumerate(clips)}


def default_database_path(body_name: str = "male1591") -> Path:
    """Where the default database of a body model is cached: ``<cache>/pose-db/<body>.npz``."""
    return cache_dir() / "pose-db" / f"{body_name.replace(os.sep, '_')}.npz"


def load_or_build_default_database(
    body: BodyModel,
    *,
    data_dir: str | Path | None = None,
    load_progress: Callable[[str, int], None] | None = None,
    sample_progress: Callable[[int, float], None] | None = None,
) -> PoseDatabase:
    """The default pose database of ``body``: cached, (re)built when its inputs change.

    Default inputs: every CMU clip of the data directory but :data:`EVALUATION_CLIPS`, at
    :data:`DEFAULT_FPS`, sampled at :data:`DEFAULT_THRESHOLD_M`. The database lives at
    :func:`default_database_path`; it is rebuilt (about half a minute) when it is missing,
    unreadable, or was built from other inputs (:func:`inputs_key`), e.g. by
    ``depthpose db build`` with other options.
    """
    clips = database_clips(data_dir)
    key = inputs_key(data_dir, clips, rest_joints=body.rest_joints, threshold=DEFAULT_THRESHOLD_M, fps=DEFAULT_FPS)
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
    db = build_database_from_clips(
        clips,
        body,
        data_dir=data_dir,
        threshold=DEFAULT_THRESHOLD_M,
        fps=DEFAULT_FPS,
        load_progress=load_progress,
        sample_progress=sample_progress,
    )
    db.save(path)
    return db
