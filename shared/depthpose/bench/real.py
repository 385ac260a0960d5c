"""The real-sensor benchmark: the tracker on real Kinect v1 depth (paper Sect. 4, on real data).

Two parts:

- **UTD-MHAD** (:mod:`depthpose.datasets.utd_mhad`): every sequence of the data directory's
  ``utd-mhad/`` tracked in each mode, compared with the Kinect SDK's skeleton that came with
  the depth.  That skeleton is a peer tracker's output, not ground truth (Shotton et al.,
  CVPR 2011; off by centimetres at hands and feet, with joint definitions of its own), so the
  figures are *distances to a reference*, reported two ways: **raw**, and **offset-corrected**:
  each joint moved by a constant offset in the torso's frame of the estimate (columns: the
  body's left, up, forward), the mean of ``R^T (reference - estimate)`` over every frame of the
  *other* subjects' sequences (:func:`cross_subject_offsets`), and, as a person's calibration
  would, over the *same* subject's other sequences (:func:`same_subject_offsets`); never over
  the frames it corrects.
  Frames where the reference itself is implausible (a bone more than
  :data:`REFERENCE_BONE_TOLERANCE` and more than :data:`REFERENCE_BONE_SLACK_M` off the
  subject's median length: limbs crossing, a lost joint) are counted and reported, and stay
  in the figures.
- **Skeltrack** (:mod:`depthpose.datasets.skeltrack`): the 12 real frames of a close upper
  body have no reference skeleton; per frame, whether the fitted Head, hands, elbows and
  shoulders lie on the person (:func:`on_person`), and how near the first five geodesic
  extrema lie to the fitted head and hands; a figure draws each frame with its fit.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from depthpose.bench.common import Progress, markdown_table, stepper
from depthpose.bench.metrics import WITHIN_M
from depthpose.body import BodyModel
from depthpose.datasets import utd_mhad
from depthpose.kinematics import forward_kinematics
from depthpose.recording import Recording
from depthpose.skeleton import BONES, JOINT_INDEX, JOINT_NAMES, N_JOINTS
from depthpose.tracker.database import PoseDatabase
from depthpose.tracker.evaluate import track_recording
from depthpose.tracker.preprocess import PrepParams, prepare_frame
from depthpose.tracker.tracker import MODES, Tracker, TrackerParams

log = logging.getLogger(__name__)

RESULTS_FORMAT = 1

#: The quick variant (CI): actions of the arms and of the whole body, both subjects, trial 1:
#: swipe left, throw, arm curl, jog, sit to stand, squat.
QUICK_ACTIONS: tuple[int, ...] = (1, 5, 16, 22, 24, 27)
QUICK_TRIALS: tuple[int, ...] = (1,)

#: A reference frame is implausible when one of its bones is this much (relative) longer or
#: shorter than the subject's median of that bone, and by more than the slack: the SDK's
#: wrist -> hand bone (6-8 cm) varies by more than 25 % in half of UTD-MHAD's frames.
REFERENCE_BONE_TOLERANCE = 0.25
REFERENCE_BONE_SLACK_M = 0.05

#: The joints of the hands figure ("hands and wrists").
HAND_JOINTS: tuple[str, ...] = ("WristLeft", "HandLeft", "WristRight", "HandRight")

#: The joints the Skeltrack check asks to be on the person.
SKELTRACK_JOINTS: tuple[str, ...] = (
    "Head",
    "HandLeft",
    "HandRight",
    "ElbowLeft",
    "ElbowRight",
    "ShoulderLeft",
    "ShoulderRight",
)


@dataclass(frozen=True, eq=False)
class SequenceRun:
    """One UTD-MHAD sequence tracked in one mode."""

    sequence: utd_mhad.Sequence
    mode: str
    estimated: np.ndarray  # (T, 20, 3) camera frame, metres; NaN without a pose
    reference: np.ndarray  # (T, 20, 3) the Kinect SDK's skeleton; NaN where it has none
    ms_per_frame: np.ndarray  # (T,) the tracker's time per frame
    global_rotations: np.ndarray  # (T, 20, 3, 3) of the estimated pose's joints; NaN without a pose

    @property
    def raw(self) -> np.ndarray:
        """(T, 20) distance of every joint to the reference, metres."""
        return np.linalg.norm(self.estimated - self.reference, axis=-1)


def select_sequences(data_dir: str | Path, *, quick: bool = False) -> list[utd_mhad.Sequence]:
    """The UTD-MHAD sequences of the data directory (the quick variant's subset with ``quick``)."""
    folder = Path(data_dir) / "utd-mhad"
    if not folder.is_dir():
        raise FileNotFoundError(f"no UTD-MHAD data in {folder}; `depthpose data fetch --only utd-mhad` fetches it")
    sequences = utd_mhad.find_sequences([folder])
    if quick:
        sequences = [s for s in sequences if s.action in QUICK_ACTIONS and s.trial in QUICK_TRIALS]
    if not sequences:
        raise FileNotFoundError(f"no UTD-MHAD sequences in {folder}")
    return sequences


def run_utd(
    sequences: Sequence[utd_mhad.Sequence],
    *,
    body: BodyModel,
    database: PoseDatabase,
    modes: Sequence[str] = MODES,
    params: TrackerParams = TrackerParams(),
    progress: Progress | None = None,
) -> list[SequenceRun]:
    """Track every sequence in every mode (a fresh tracker state per sequence)."""
    trackers = {mode: Tracker(body, database, mode=mode, params=params) for mode in modes}
    runs = []
    for sequence in sequences:
        recording = utd_mhad.read_sequence(sequence)
        for mode in modes:
            run = track_recording(trackers[mode], recording, progress=stepper(progress, f"{sequence.name}: {mode}"))
            runs.append(
                SequenceRun(
                    sequence=sequence,
                    mode=mode,
                    estimated=np.stack([e.joints for e in run.estimates]),
                    reference=np.asarray(recording.joints, dtype=np.float64),
                    ms_per_frame=np.array([e.timings_ms["total"] for e in run.estimates]),
                    global_rotations=np.stack([_global_rotations(body, e.pose) for e in run.estimates]),
                )
            )
    return runs


def _global_rotations(body: BodyModel, pose) -> np.ndarray:
    if pose is None:
        return np.full((N_JOINTS, 3, 3), np.nan)
    return forward_kinematics(body.rest_joints, pose.root_position, pose.rotations)[1]


def definition_offsets(runs: Sequence[SequenceRun], *, within_m: float = 0.25) -> np.ndarray:
    """(20, 3) metres: per joint, the median over frames of ``G_j^T (reference - estimate)``
    in the frame of the joint's own bone (``G_j`` its global rotation in the fit), over the
    frames where the joint is within ``within_m`` of the reference: the measurement behind
    :data:`depthpose.body.kinect.KINECT_OFFSETS_M`."""
    glob = np.concatenate([r.global_rotations for r in runs])
    difference = np.concatenate([r.reference - r.estimated for r in runs])
    local = np.einsum("tjba,tjb->tja", glob, difference)
    distance = np.linalg.norm(difference, axis=-1)
    out = np.zeros((N_JOINTS, 3))
    for j in range(N_JOINTS):
        keep = np.isfinite(local[:, j]).all(axis=1) & (distance[:, j] < within_m)
        if keep.any():
            out[j] = np.median(local[keep, j], axis=0)
    return out


def torso_frames(joints: np.ndarray) -> np.ndarray:
    """(T, 3, 3) the torso's frame of each pose, columns (left, up, forward).

    ``left`` from the right to the left shoulder plus the right to the left hip, ``up`` from
    HipCenter to ShoulderCenter made orthogonal to it, ``forward = left x up`` (the way the
    body faces).  NaN where a joint is unknown.
    """
    j = np.asarray(joints, dtype=np.float64)
    left = (
        j[:, JOINT_INDEX["ShoulderLeft"]]
        - j[:, JOINT_INDEX["ShoulderRight"]]
        + j[:, JOINT_INDEX["HipLeft"]]
        - j[:, JOINT_INDEX["HipRight"]]
    )
    left /= np.linalg.norm(left, axis=1, keepdims=True)
    up = j[:, JOINT_INDEX["ShoulderCenter"]] - j[:, JOINT_INDEX["HipCenter"]]
    up -= np.sum(up * left, axis=1, keepdims=True) * left
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    return np.stack([left, up, np.cross(left, up)], axis=2)


def torso_offsets(estimated: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, int]:
    """(20, 3) the mean of ``R^T (reference - estimated)`` per joint over the frames where
    both are known (``R`` the estimate's torso frame), and the number of those frames."""
    frames = torso_frames(estimated)
    local = np.einsum("tba,tjb->tja", frames, reference - estimated)
    ok = np.isfinite(local).all(axis=(1, 2))
    if not ok.any():
        return np.zeros((N_JOINTS, 3)), 0
    return local[ok].mean(axis=0), int(ok.sum())


def cross_subject_offsets(runs: Sequence[SequenceRun]) -> dict[int, np.ndarray]:
    """Per subject, the per-joint constant offset estimated on all the other subjects' frames
    (:func:`torso_offsets`); zeros when there is no other subject.  Runs of one mode."""
    subjects = sorted({r.sequence.subject for r in runs})
    out = {}
    for subject in subjects:
        others = [r for r in runs if r.sequence.subject != subject]
        if not others:
            out[subject] = np.zeros((N_JOINTS, 3))
            continue
        out[subject], _ = torso_offsets(
            np.concatenate([r.estimated for r in others]), np.concatenate([r.reference for r in others])
        )
    return out


def same_subject_offsets(runs: Sequence[SequenceRun]) -> list[np.ndarray]:
    """Per run, the per-joint constant offset estimated on every frame of the same subject's
    *other* sequences (:func:`torso_offsets`; leave one sequence out); zeros when the subject
    has no other.  Runs of one mode."""
    out = []
    for k, run in enumerate(runs):
        others = [r for i, r in enumerate(runs) if i != k and r.sequence.subject == run.sequence.subject]
        if not others:
            out.append(np.zeros((N_JOINTS, 3)))
            continue
        offsets, _ = torso_offsets(
            np.concatenate([r.estimated for r in others]), np.concatenate([r.reference for r in others])
        )
        out.append(offsets)
    return out


def corrected_distances(run: SequenceRun, offsets: np.ndarray) -> np.ndarray:
    """(T, 20) distances to the reference after moving each joint by its offset in the torso frame."""
    frames = torso_frames(run.estimated)
    moved = run.estimated + np.einsum("tab,jb->tja", frames, offsets)
    return np.linalg.norm(moved - run.reference, axis=-1)


def implausible_reference(runs: Sequence[SequenceRun]) -> dict[str, np.ndarray]:
    """Per sequence name, (T,) True where a bone of the reference is more than
    :data:`REFERENCE_BONE_TOLERANCE` and :data:`REFERENCE_BONE_SLACK_M` off its subject's
    median length (or unknown)."""
    by_subject: dict[int, list[np.ndarray]] = {}
    for r in runs:
        by_subject.setdefault(r.sequence.subject, []).append(_bone_lengths(r.reference))
    medians = {s: np.nanmedian(np.concatenate(v), axis=0) for s, v in by_subject.items()}
    out = {}
    for r in runs:
        lengths = _bone_lengths(r.reference)
        median = medians[r.sequence.subject]
        with np.errstate(invalid="ignore"):
            off = np.abs(lengths - median) > np.maximum(REFERENCE_BONE_TOLERANCE * median, REFERENCE_BONE_SLACK_M)
        out[r.sequence.name] = off.any(axis=1) | ~np.isfinite(lengths).all(axis=1)
    return out


def _bone_lengths(joints: np.ndarray) -> np.ndarray:
    return np.stack([np.linalg.norm(joints[:, c] - joints[:, p], axis=-1) for p, c in BONES], axis=1)


# ----------------------------------------------------------------------------- summary


def summarise(runs: Sequence[SequenceRun], *, within_m: float = WITHIN_M) -> dict:
    """The UTD-MHAD results document (standard JSON): per mode, overall, per subject, per
    action and per joint, raw and offset-corrected, the share within ``within_m`` (raw),
    the hands and wrists, time per frame, and the implausible reference frames."""
    modes = list(dict.fromkeys(r.mode for r in runs))
    first = [r for r in runs if r.mode == modes[0]]
    flagged = implausible_reference(first)
    results: dict = {
        "format": RESULTS_FORMAT,
        "modes": modes,
        "joint_names": list(JOINT_NAMES),
        "within_m": within_m,
        "sequences": len(first),
        "frames": int(sum(len(r.reference) for r in first)),
        "subjects": sorted({r.sequence.subject for r in first}),
        "implausible_reference_frames": int(sum(f.sum() for f in flagged.values())),
        "reference": utd_mhad.REFERENCE_NOTE,
        "offsets": (
            "per joint, a constant vector in the estimate's torso frame (left, up, forward), the "
            "mean of R^T (reference - estimate) over every frame of the other subject(s) "
            "(corrected), or of the same subject's other sequences (corrected, own subject: a "
            "person's calibration); never estimated on the frames it corrects"
        ),
        "by_mode": {},
    }
    for mode in modes:
        mine = [r for r in runs if r.mode == mode]
        offsets = cross_subject_offsets(mine)
        raw = [r.raw for r in mine]
        corr = [corrected_distances(r, offsets[r.sequence.subject]) for r in mine]
        own = [corrected_distances(r, o) for r, o in zip(mine, same_subject_offsets(mine))]
        results["by_mode"][mode] = {
            "overall": _figures(*_pick(mine, raw, corr, own, lambda r: True), within_m),
            "by_subject": {
                str(s): _figures(*_pick(mine, raw, corr, own, lambda r, s=s: r.sequence.subject == s), within_m)
                for s in sorted({r.sequence.subject for r in mine})
            },
            "by_action": {
                str(a): {
                    "name": utd_mhad.ACTIONS[a - 1] if 1 <= a <= len(utd_mhad.ACTIONS) else str(a),
                    **_figures(*_pick(mine, raw, corr, own, lambda r, a=a: r.sequence.action == a), within_m),
                }
                for a in sorted({r.sequence.action for r in mine})
            },
            "offsets_mm": {
                str(s): {n: [round(1000 * float(c), 1) for c in o] for n, o in zip(JOINT_NAMES, off)}
                for s, off in offsets.items()
            },
        }
    return results


def _pick(runs, raw, corr, own, keep) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    chosen = [k for k, r in enumerate(runs) if keep(r)]
    return (
        np.concatenate([raw[k] for k in chosen]),
        np.concatenate([corr[k] for k in chosen]),
        np.concatenate([own[k] for k in chosen]),
        np.concatenate([runs[k].ms_per_frame for k in chosen]),
    )


def _figures(raw: np.ndarray, corr: np.ndarray, own: np.ndarray, ms: np.ndarray, within_m: float) -> dict:
    """Means in millimetres over the joints of the frames with a pose and a reference: raw,
    corrected by the other subjects' offsets (``corr``) and by the same subject's (``own``)."""
    known = np.isfinite(raw)
    hands = [JOINT_INDEX[n] for n in HAND_JOINTS]
    median_ms = float(np.median(ms)) if len(ms) else float("nan")
    return {
        "frames": int(len(raw)),
        "frames_without_pose": int(np.count_nonzero(~known.any(axis=1))),
        "raw_mm": _mm(np.nanmean(raw)),
        "corrected_mm": _mm(np.nanmean(corr)),
        "hands_raw_mm": _mm(np.nanmean(raw[:, hands])),
        "hands_corrected_mm": _mm(np.nanmean(corr[:, hands])),
        "corrected_own_mm": _mm(np.nanmean(own)),
        "hands_corrected_own_mm": _mm(np.nanmean(own[:, hands])),
        "within_share": round(float(np.count_nonzero(raw < within_m)) / max(int(np.count_nonzero(known)), 1), 4),
        "per_joint_raw_mm": {n: _mm(np.nanmean(raw[:, j])) for j, n in enumerate(JOINT_NAMES)},
        "per_joint_corrected_mm": {n: _mm(np.nanmean(corr[:, j])) for j, n in enumerate(JOINT_NAMES)},
        "per_joint_corrected_own_mm": {n: _mm(np.nanmean(own[:, j])) for j, n in enumerate(JOINT_NAMES)},
        "median_ms_per_frame": round(median_ms, 3),
        "frames_per_second": round(1000.0 / median_ms, 1) if median_ms > 0 else None,
    }


def _mm(value: float) -> float | None:
    return None if not np.isfinite(value) else round(1000.0 * float(value), 1)


# ----------------------------------------------------------------------------- Skeltrack


#: :func:`on_person`'s verdicts per joint.
OFF_PERSON, ON_SURFACE, HIDDEN = 0, 1, 2


def on_person(
    joints: np.ndarray,
    depth_m: np.ndarray,
    recording_intrinsics,
    *,
    margin_px: int = 3,
    in_front_m: float = 0.05,
    behind_m: float = 0.25,
    hidden_window_px: int = 12,
) -> np.ndarray:
    """(20,) int8, per joint whether it lies on the person, judged on the prepared depth
    ``depth_m`` (metres, 0 off the body): it projects within ``margin_px`` of a body pixel and

    - :data:`ON_SURFACE`: sits at most ``in_front_m`` in front of and ``behind_m`` behind the
      surface seen there (a joint lies inside its body part), or
    - :data:`HIDDEN`: lies farther behind that surface, hidden by a nearer part of the body
      (an elbow behind the fist of a forearm pointing at the camera), yet no more than
      ``behind_m`` behind the farthest body surface within ``hidden_window_px`` (the body
      part it belongs to, whose own surface the sensor cannot see);
    - :data:`OFF_PERSON` otherwise (in free space, or behind the body).
    """
    height, width = depth_m.shape
    out = np.full(len(joints), OFF_PERSON, dtype=np.int8)
    if not np.isfinite(joints).all():
        return out
    uv = np.rint(recording_intrinsics.project(joints)).astype(int)

    def seen_around(u: int, v: int, radius: int) -> np.ndarray:
        window = depth_m[max(v - radius, 0) : max(v + radius + 1, 0), max(u - radius, 0) : max(u + radius + 1, 0)]
        return window[window > 0]

    for j, (u, v) in enumerate(uv):
        seen = seen_around(u, v, margin_px)
        if not seen.size:
            continue
        gap = joints[j, 2] - seen
        if np.any((gap > -in_front_m) & (gap < behind_m)):
            out[j] = ON_SURFACE
        elif np.all(gap >= behind_m) and joints[j, 2] - seen_around(u, v, hidden_window_px).max() < behind_m:
            out[j] = HIDDEN
    return out


def run_skeltrack(
    recording: Recording, *, body: BodyModel, database: PoseDatabase, params: TrackerParams = TrackerParams()
) -> dict:
    """The Skeltrack check (module docstring): per frame the joints on the person and the
    first five extrema's distances to the fitted Head and hands; the estimates for drawing.
    The frames are snapshots minutes apart, not a video: each is tracked from scratch."""
    tracker = Tracker(body, database, params=params)
    estimates = []
    for frame in recording:  # snapshots, not a video: each frame from scratch
        tracker.reset()
        estimates.append(tracker.track(frame.depth, recording.intrinsics, recording.background))
    frames = []
    for k, estimate in enumerate(estimates):
        prepared = prepare_frame(recording.depth[k], recording.intrinsics, recording.background, params=params.prep)
        verdict = on_person(estimate.joints, prepared.depth_m, prepared.intrinsics)
        checked = {n: bool(verdict[JOINT_INDEX[n]] != OFF_PERSON) for n in SKELTRACK_JOINTS}
        hidden = [n for n in SKELTRACK_JOINTS if verdict[JOINT_INDEX[n]] == HIDDEN]
        near = {}
        for name in ("Head", "HandLeft", "HandRight"):
            if len(estimate.extrema5) and np.isfinite(estimate.joints).all():
                near[name] = _mm(
                    float(np.min(np.linalg.norm(estimate.extrema5 - estimate.joints[JOINT_INDEX[name]], axis=1)))
                )
            else:
                near[name] = None
        frames.append(
            {
                "index": k,
                "has_person": estimate.has_person,
                "winner": estimate.winner,
                "on_person": checked,
                "all_on_person": all(checked.values()),
                "hidden": hidden,
                "nearest_extremum_mm": near,
                "ms": round(estimate.timings_ms["total"], 2),
            }
        )
    return {
        "frames": frames,
        "frames_all_on_person": sum(f["all_on_person"] for f in frames),
        "n_frames": len(frames),
        "joints_checked": list(SKELTRACK_JOINTS),
        "estimates": estimates,
    }


def skeltrack_params(recording: Recording, params: TrackerParams = TrackerParams()) -> TrackerParams:
    """The tracker's parameters for the 640x480 Skeltrack frames: worked at 320x240 as
    ``depthpose track`` does."""
    from dataclasses import replace

    return replace(params, prep=PrepParams(downsample=2 if recording.intrinsics.width > 320 else 1))


# ----------------------------------------------------------------------------- Markdown


def markdown(results: dict, skeltrack: dict | None = None, *, header: str = "") -> str:
    """The results as Markdown tables (``header`` first: command, date, machine)."""
    modes = results["modes"]
    lines = [header] if header else []
    lines += [
        "## UTD-MHAD: distance to the Kinect SDK's skeleton",
        "",
        f"{results['sequences']} sequences, {results['frames']} frames, subjects "
        f"{', '.join(map(str, results['subjects']))}. The reference is {results['reference']}: "
        "these are distances to a peer tracker, not errors. Offset-corrected: "
        f"{results['offsets']}. Reference frames with a bone more than "
        f"{round(100 * REFERENCE_BONE_TOLERANCE)} % and {round(100 * REFERENCE_BONE_SLACK_M)} cm off the "
        "subject's median: "
        f"{results['implausible_reference_frames']} (kept in the figures).",
        "",
    ]
    header_row = [
        "mode",
        "raw (mm)",
        "corrected (mm)",
        "corrected, own subject (mm)",
        "hands+wrists raw",
        "hands+wrists corr.",
        "hands+wrists corr., own",
        "within 10 cm (raw)",
        "ms/frame (median)",
        "frames/s",
    ]
    rows = []
    for m in modes:
        o = results["by_mode"][m]["overall"]
        rows.append(
            [
                m,
                _f(o["raw_mm"]),
                _f(o["corrected_mm"]),
                _f(o["corrected_own_mm"]),
                _f(o["hands_raw_mm"]),
                _f(o["hands_corrected_mm"]),
                _f(o["hands_corrected_own_mm"]),
                _pct(o["within_share"]),
                f"{o['median_ms_per_frame']:.1f}",
                _f(o["frames_per_second"]),
            ]
        )
    lines += markdown_table(header_row, rows) + [""]
    lines += ["Per subject, raw / corrected / corrected by the own subject's offsets (mm):", ""]
    subjects = list(results["by_mode"][modes[0]]["by_subject"])
    lines += markdown_table(
        ["subject"] + modes,
        [
            [s]
            + [
                f"{_f(results['by_mode'][m]['by_subject'][s]['raw_mm'])} / "
                f"{_f(results['by_mode'][m]['by_subject'][s]['corrected_mm'])} / "
                f"{_f(results['by_mode'][m]['by_subject'][s]['corrected_own_mm'])}"
                for m in modes
            ]
            for s in subjects
        ],
    ) + [""]
    lines += ["Per action, raw / corrected / corrected by the own subject's offsets (mm):", ""]
    actions = results["by_mode"][modes[0]]["by_action"]
    lines += markdown_table(
        ["action"] + modes,
        [
            [f"{a} {actions[a]['name']}"]
            + [
                f"{_f(results['by_mode'][m]['by_action'][a]['raw_mm'])} / "
                f"{_f(results['by_mode'][m]['by_action'][a]['corrected_mm'])} / "
                f"{_f(results['by_mode'][m]['by_action'][a]['corrected_own_mm'])}"
                for m in modes
            ]
            for a in actions
        ],
    ) + [""]
    lines += ["Per joint, raw / corrected / corrected by the own subject's offsets (mm):", ""]
    lines += markdown_table(
        ["joint"] + modes,
        [
            [n]
            + [
                f"{_f(results['by_mode'][m]['overall']['per_joint_raw_mm'][n])} / "
                f"{_f(results['by_mode'][m]['overall']['per_joint_corrected_mm'][n])} / "
                f"{_f(results['by_mode'][m]['overall']['per_joint_corrected_own_mm'][n])}"
                for m in modes
            ]
            for n in JOINT_NAMES
        ],
    ) + [""]
    if skeltrack is not None:
        lines += [
            "## Skeltrack: 12 real Kinect v1 frames of a close upper body (no reference skeleton)",
            "",
            f"Frames with {', '.join(skeltrack['joints_checked'])} all on the person (projected within 3 px "
            f"of a body pixel, at most 5 cm in front of and 25 cm behind its surface, or hidden behind a "
            f"nearer part of the body and at most 25 cm behind the farthest surface within 12 px): "
            f"{skeltrack['frames_all_on_person']} of {skeltrack['n_frames']}.",
            "",
        ]
        lines += markdown_table(
            ["frame", "winner", "off the person", "hidden", "extremum to Head / HandLeft / HandRight (mm)"],
            [
                [
                    str(f["index"]),
                    f["winner"],
                    ", ".join(n for n, ok in f["on_person"].items() if not ok) or "-",
                    ", ".join(f["hidden"]) or "-",
                    " / ".join(_f(f["nearest_extremum_mm"][n]) for n in ("Head", "HandLeft", "HandRight")),
                ]
                for f in skeltrack["frames"]
            ],
        ) + [""]
    return "\n".join(lines) + "\n"


def _f(value) -> str:
    return "-" if value is None else f"{value:.0f}"


def _pct(value) -> str:
    return "-" if value is None else f"{100 * value:.1f} %"


def skeltrack_sheet(recording: Recording, skeltrack: dict, path: Path, *, columns: int = 4) -> Path:
    """A PNG of every Skeltrack frame with the fitted skeleton and the first five extrema
    (numbered in the order found), titled with the joints off the person; returns ``path``."""
    from depthpose import draw

    tiles = []
    for frame, estimate in zip(skeltrack["frames"], skeltrack["estimates"]):
        image = draw.depth_to_rgb(recording.depth[frame["index"]])
        if estimate.has_person:
            draw.draw_skeleton(image, recording.intrinsics.project(estimate.joints))
            if len(estimate.extrema5):
                draw.draw_points(
                    image,
                    recording.intrinsics.project(estimate.extrema5),
                    labels=[str(i + 1) for i in range(len(estimate.extrema5))],
                )
        off = [n for n, ok in frame["on_person"].items() if not ok]
        caption = "all on the person" if not off else "off: " + ", ".join(off)
        if frame["hidden"]:
            caption += "; hidden: " + ", ".join(frame["hidden"])
        draw.draw_text(image, f"frame {frame['index']}: {caption}")
        tiles.append(image)
    blank = np.zeros_like(tiles[0])
    tiles += [blank] * (-len(tiles) % columns)
    rows = [np.concatenate(tiles[i : i + columns], axis=1) for i in range(0, len(tiles), columns)]
    return draw.save_png(path, np.concatenate(rows, axis=0))
