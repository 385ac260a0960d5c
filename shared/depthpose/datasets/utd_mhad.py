"""UTD-MHAD: real Kinect v1 depth with the Kinect SDK's skeleton, as recordings.

The UTD Multimodal Human Action Dataset (Chen, Jafari and Kehtarnavaz, ICIP 2015) holds, per
sequence ``aA_sS_tT`` (action A of 27, subject S, trial T), a depth file
``Depth/aA_sS_tT_depth.mat`` (``d_depth``: uint16 (240, 320, T) millimetres, background and
floor removed) and a skeleton file ``Skeleton/aA_sS_tT_skeleton.mat`` (``d_skel``: float64
(20, 3, T) metres, camera frame), both at 30 fps.

What the files are (checked by projecting the skeletons onto the depth, see
``../shared/data/README.md``):

- the images are stored **mirrored**: the person's left shoulder appears on the image's
  left.  Flipping the columns gives the camera's view; the skeleton's ``(x, y, z)`` are then
  the project's camera frame as they are (+X to the camera's left, +Y up, +Z along the view),
  seen at ``u = 159 - f x / z``, ``v = 120 - f y / z`` with ``f = 285.63`` px;
- the joint order is the Kinect SDK's with its first four reversed (head, shoulder centre,
  spine, hip centre, then the left arm, the right arm, the left leg, the right leg);
- the joints are the **Kinect SDK v1 tracker's output** (Shotton et al., CVPR 2011), not
  motion capture: a peer's answer on the same frames, off by several centimetres at hands
  and feet and defining some joints (HipCenter, the shoulders) its own way.  The recording's
  ``meta["joints"]`` says so, and ``depthpose track`` reports distances to a reference
  rather than errors;
- the two streams are **not aligned by index**: depth frame ``t`` shows the body that the
  skeleton's frame ``t - 1.5`` describes (:data:`SKELETON_LEAD_FRAMES`, 50 ms).  Measured on
  the data alone (:func:`surface_distance_by_lead`): the SDK's elbows, wrists and hands lie
  27.0 mm from the nearest point of the depth at a lead of 1.5 frames against 42.2 mm at 0,
  over all 215 sequences; per sequence the best lead has quartiles 1.5 and 1.75 frames.  The
  importer interpolates the skeleton to the depth's instants.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from depthpose.camera import Intrinsics
from depthpose.recording import Recording, RecordingError
from depthpose.skeleton import JOINT_NAMES, N_JOINTS

#: The depth camera of the dataset at its 320x240, in the camera's (unmirrored) view.
UTD_MHAD_CAMERA = Intrinsics(285.63, 285.63, 159.0, 120.0, 320, 240)
FPS = 30.0

#: Frames by which the skeleton's index runs ahead of the depth's: depth frame ``t`` goes with
#: the skeleton interpolated at ``t - SKELETON_LEAD_FRAMES`` (module docstring).
SKELETON_LEAD_FRAMES = 1.5
#: The largest lead :func:`read_sequence` accepts (a second at 30 fps).
MAX_LEAD_FRAMES = 30.0

#: The joints whose distance to the depth surface tells the streams' alignment: the fastest
#: (the arms'), where a frame's shift shows most.
ALIGNMENT_JOINTS: tuple[str, ...] = ("ElbowLeft", "WristLeft", "HandLeft", "ElbowRight", "WristRight", "HandRight")

#: The file's joint order (``Skeleton_joint_order.txt``) by our names: row k of ``d_skel`` is
#: joint ``FILE_JOINTS[k]``.
FILE_JOINTS: tuple[str, ...] = (
    "Head",
    "ShoulderCenter",
    "Spine",
    "HipCenter",
    "ShoulderLeft",
    "ElbowLeft",
    "WristLeft",
    "HandLeft",
    "ShoulderRight",
    "ElbowRight",
    "WristRight",
    "HandRight",
    "HipLeft",
    "KneeLeft",
    "AnkleLeft",
    "FootLeft",
    "HipRight",
    "KneeRight",
    "AnkleRight",
    "FootRight",
)
#: Row of ``d_skel`` for each of :data:`depthpose.skeleton.JOINT_NAMES`.
_FILE_ROW = np.array([FILE_JOINTS.index(name) for name in JOINT_NAMES], dtype=np.intp)

#: The 27 actions, numbered as in the paper (1-based).
ACTIONS: tuple[str, ...] = (
    "swipe left",
    "swipe right",
    "wave",
    "clap",
    "throw",
    "arm cross",
    "basketball shoot",
    "draw x",
    "draw circle (clockwise)",
    "draw circle (counter-clockwise)",
    "draw triangle",
    "bowling",
    "boxing",
    "baseball swing",
    "tennis swing",
    "arm curl",
    "tennis serve",
    "push",
    "knock",
    "catch",
    "pick up and throw",
    "jog",
    "walk in place",
    "sit to stand",
    "stand to sit",
    "lunge",
    "squat",
)

_NAME = re.compile(r"a(\d+)_s(\d+)_t(\d+)")

REFERENCE_NOTE = (
    "the Kinect SDK v1 skeleton (Shotton et al., CVPR 2011) that came with the depth: "
    "a peer tracker's output on the same frames, not ground truth"
)


@dataclass(frozen=True, slots=True)
class Sequence:
    """One UTD-MHAD sequence on disk."""

    action: int
    subject: int
    trial: int
    depth_path: Path
    skeleton_path: Path

    @property
    def name(self) -> str:
        return f"a{self.action}_s{self.subject}_t{self.trial}"

    @property
    def action_name(self) -> str:
        return ACTIONS[self.action - 1] if 1 <= self.action <= len(ACTIONS) else f"action {self.action}"


def sequence_of(depth_path: str | os.PathLike, skeleton_path: str | os.PathLike | None = None) -> Sequence:
    """The sequence of a ``aA_sS_tT_depth.mat`` file; its skeleton file is ``skeleton_path``
    or found beside it (the same folder, or ``../Skeleton/``)."""
    depth_path = Path(depth_path)
    match = _NAME.match(depth_path.name)
    if not depth_path.name.endswith("_depth.mat") or match is None:
        raise RecordingError(f"{depth_path}: not a UTD-MHAD depth file (aA_sS_tT_depth.mat expected)")
    if not depth_path.is_file():
        raise RecordingError(f"{depth_path}: no such file")
    if skeleton_path is None:
        name = depth_path.name.replace("_depth.mat", "_skeleton.mat")
        candidates = [depth_path.with_name(name), depth_path.parent.parent / "Skeleton" / name]
        found = [p for p in candidates if p.is_file()]
        if not found:
            raise RecordingError(
                f"{depth_path}: no skeleton file beside it (looked for {' and '.join(str(p) for p in candidates)})"
            )
        skeleton_path = found[0]
    skeleton_path = Path(skeleton_path)
    if not skeleton_path.is_file():
        raise RecordingError(f"{skeleton_path}: no such file")
    action, subject, trial = (int(g) for g in match.groups())
    return Sequence(action, subject, trial, depth_path, skeleton_path)


def find_sequences(paths: Iterable[str | os.PathLike]) -> list[Sequence]:
    """The sequences named by ``paths``: depth files (each optionally followed by its
    skeleton file) and directories (every ``*_depth.mat`` below them), in order of
    action, subject, trial; duplicates once."""
    found: dict[Path, Sequence] = {}
    items = [Path(p) for p in paths]
    k = 0
    while k < len(items):
        path = items[k]
        if path.is_dir():
            depth_files = sorted(path.rglob("*_depth.mat"))
            if not depth_files:
                raise RecordingError(f"{path}: no UTD-MHAD depth files (*_depth.mat) in it")
            for depth_file in depth_files:
                found.setdefault(depth_file.resolve(), sequence_of(depth_file))
        elif k + 1 < len(items) and items[k + 1].name.endswith("_skeleton.mat"):
            found.setdefault(path.resolve(), sequence_of(path, items[k + 1]))
            k += 1
        elif path.name.endswith("_skeleton.mat"):
            raise RecordingError(f"{path}: a skeleton file must follow its depth file")
        else:
            found.setdefault(path.resolve(), sequence_of(path))
        k += 1
    return sorted(found.values(), key=lambda s: (s.action, s.subject, s.trial))


def frame_count(sequence: Sequence) -> int:
    """The number of frames of a sequence, from its skeleton file alone (the depth file is
    ~50 times larger); :func:`read_sequence` checks that the depth has as many."""
    return _skeleton(sequence).shape[2]


def _skeleton(sequence: Sequence) -> np.ndarray:
    skeleton = _load_mat_array(sequence.skeleton_path, "d_skel")
    if skeleton.ndim != 3 or skeleton.shape[:2] != (N_JOINTS, 3):
        raise RecordingError(f"{sequence.skeleton_path}: d_skel must be (20, 3, T), got {skeleton.shape}")
    return skeleton


def read_sequence(sequence: Sequence, *, skeleton_lead_frames: float = SKELETON_LEAD_FRAMES) -> Recording:
    """One UTD-MHAD sequence as a :class:`~depthpose.recording.Recording`.

    The depth is flipped to the camera's view, the skeleton reordered to
    :data:`~depthpose.skeleton.JOINT_NAMES` and interpolated to the depth's instants
    (:func:`align_skeleton`, ``skeleton_lead_frames``; 0 keeps the file's pairing) as the
    recording's ``joints`` (a reference, see the module docstring: ``meta["joints"]``),
    timestamps ``k / 30`` s, intrinsics :data:`UTD_MHAD_CAMERA`, no background (it was removed
    at the source).
    """
    if not (np.isfinite(skeleton_lead_frames) and abs(skeleton_lead_frames) <= MAX_LEAD_FRAMES):
        raise ValueError(f"the skeleton's lead must be within +-{MAX_LEAD_FRAMES} frames, got {skeleton_lead_frames}")
    depth = _load_mat_array(sequence.depth_path, "d_depth")
    if depth.ndim != 3 or depth.shape[:2] != UTD_MHAD_CAMERA.shape:
        raise RecordingError(f"{sequence.depth_path}: d_depth must be (240, 320, T), got {depth.shape}")
    skeleton = _skeleton(sequence)
    if depth.shape[2] != skeleton.shape[2]:
        raise RecordingError(
            f"{sequence.name}: {depth.shape[2]} depth frames but {skeleton.shape[2]} "
            f"skeleton frames ({sequence.depth_path.name}, {sequence.skeleton_path.name})"
        )
    if not np.issubdtype(depth.dtype, np.integer) or depth.min(initial=0) < 0 or depth.max(initial=0) > 65535:
        raise RecordingError(f"{sequence.depth_path}: d_depth must be millimetres (uint16), got {depth.dtype}")
    frames = np.ascontiguousarray(depth.transpose(2, 0, 1)[:, :, ::-1], dtype=np.uint16)
    joints = skeleton.transpose(2, 0, 1)[:, _FILE_ROW].astype(np.float64)
    # A skeleton the SDK did not track comes as zeros: unknown, not at the sensor.
    joints[~np.isfinite(joints).all(axis=-1) | (joints[..., 2] <= 0)] = np.nan
    joints = align_skeleton(joints, skeleton_lead_frames).astype(np.float32)
    meta = {
        "source": "UTD-MHAD (Chen, Jafari, Kehtarnavaz, ICIP 2015): real Microsoft Kinect v1 depth",
        "licence": "freely available for research; cite the paper",
        "camera": "kinect-half",
        "intrinsics": "f = 285.63 px, principal point (159, 120) at 320x240 in the camera's view "
        "(fitted by projecting the skeletons onto the depth)",
        "sequence": sequence.name,
        "action": sequence.action,
        "action_name": sequence.action_name,
        "subject": sequence.subject,
        "trial": sequence.trial,
        "files": [sequence.depth_path.name, sequence.skeleton_path.name],
        "mirrored": "stored mirrored; columns flipped to the camera's view on import",
        "background_removed": True,
        "joints": {
            "kind": "reference",
            "by": "Kinect SDK v1",
            "note": REFERENCE_NOTE,
            "aligned": f"interpolated to the depth's instants: frame t holds the file's skeleton at "
            f"t - {skeleton_lead_frames:g} (the streams' offset measured on the data; unknown where "
            "that instant lies outside the file's frames)",
        },
    }
    return Recording(
        depth=frames, timestamps=np.arange(len(frames)) / FPS, intrinsics=UTD_MHAD_CAMERA, joints=joints, meta=meta
    )


def align_skeleton(joints: np.ndarray, lead_frames: float) -> np.ndarray:
    """(T, 20, 3): ``joints`` (T, 20, 3, NaN = unknown) linearly interpolated at the instants
    ``t - lead_frames``; NaN where such an instant lies outside ``[0, T - 1]`` or a joint
    is unknown at either neighbour."""
    joints = np.asarray(joints, dtype=np.float64)
    count = len(joints)
    instants = np.arange(count) - lead_frames
    below = np.floor(instants).astype(np.intp)
    weight = (instants - below)[:, None, None]
    inside = (below >= 0) & (below <= count - 1) & ((below < count - 1) | (weight[:, 0, 0] == 0))
    out = np.full_like(joints, np.nan)
    lo = below[inside]
    hi = np.minimum(lo + 1, count - 1)
    w = weight[inside]
    # A zero weight must not let an unknown upper neighbour spoil a known frame.
    upper = np.where(w > 0, joints[hi], 0.0)
    out[inside] = (1 - w) * joints[lo] + w * upper
    return out


def surface_distance_by_lead(sequence: Sequence, leads: Iterable[float]) -> np.ndarray:
    """The measurement behind :data:`SKELETON_LEAD_FRAMES`: per lead (frames), the mean distance
    (metres) of the SDK's :data:`ALIGNMENT_JOINTS` aligned by that lead to the nearest point
    of the depth, over the frames where every lead has a skeleton.  Tracker-independent: the
    depth and the SDK's joints only."""
    from scipy.spatial import cKDTree

    recording = read_sequence(sequence, skeleton_lead_frames=0.0)
    skeleton = np.asarray(recording.joints, dtype=np.float64)  # read_sequence always gives joints
    leads = np.asarray(list(leads), dtype=np.float64)
    arms = [JOINT_NAMES.index(name) for name in ALIGNMENT_JOINTS]
    aligned = np.stack([align_skeleton(skeleton, lead)[:, arms] for lead in leads])  # (L, T, 6, 3)
    frames = np.flatnonzero(np.isfinite(aligned).all(axis=(0, 2, 3)))
    totals = np.zeros(len(leads))
    for t in frames:
        depth = recording.depth[t]
        points = recording.intrinsics.backproject(depth / 1000.0)[depth > 0]
        distances, _ = cKDTree(points).query(aligned[:, t].reshape(-1, 3))
        totals += distances.reshape(len(leads), -1).mean(axis=1)
    return totals / max(len(frames), 1)


def _load_mat_array(path: Path, key: str) -> np.ndarray:
    """The array ``key`` of a MATLAB file, every failure a :class:`RecordingError` naming it."""
    from scipy.io import loadmat
    from scipy.io.matlab import MatReadError

    try:
        content = loadmat(path, variable_names=[key])
    except (MatReadError, ValueError, TypeError, OSError, NotImplementedError, EOFError) as exc:
        raise RecordingError(f"{path}: not a readable MATLAB file ({exc})") from None
    if key not in content:
        from scipy.io import whosmat

        have = sorted(name for name, _, _ in whosmat(path))
        raise RecordingError(f"{path}: no variable {key!r} (has {', '.join(have) or 'none'})")
    return np.asarray(content[key])
