"""The accuracy with several people in view (issue 13): the two-person sequences of the suite
(:data:`~depthpose.bench.suite.PEOPLE_SUITE`) through the :class:`~depthpose.tracker.multi.MultiTracker`.

Per sequence and mode, each true person is matched frame by frame to one of the people the
MultiTracker tracks (:func:`match_people`) and measured as a single-person sequence is
(:func:`~depthpose.bench.metrics.error_summary`), beside the same person tracked alone by a
:class:`~depthpose.tracker.tracker.Tracker` (the same frames and noise without the others,
:meth:`~depthpose.bench.suite.SequenceSpec.alone`); the ids they got (one: kept through the
sequence); and after the longest stretch they are hidden behind another (their true visible
share under :data:`HIDDEN_SHARE`), the frames from their reappearance until their mean joint
error is under 10 cm.  :func:`summarise` makes the ``people`` part of the accuracy results
document, :func:`markdown` its table.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from depthpose.bench.accuracy import load_meshes, track_guarded
from depthpose.bench.common import Progress, int_cell, markdown_table, mm_cell, stepper
from depthpose.bench.metrics import WITHIN_M, error_summary, recovery_frames
from depthpose.bench.suite import FPS, SequenceSpec, check_split, simulate_sequence, tracking_downsample
from depthpose.body import BodyModel
from depthpose.recording import Recording
from depthpose.skeleton import N_JOINTS
from depthpose.tracker.database import PoseDatabase
from depthpose.tracker.evaluate import TrackRun, joint_errors
from depthpose.tracker.multi import MultiTracker
from depthpose.tracker.preprocess import PrepParams
from depthpose.tracker.tracker import MODES, Tracker, TrackerParams

log = logging.getLogger(__name__)

#: A person is hidden while less than this share of their surface is in sight (the simulator's
#: ``people_visible``): half of a body is no pose to follow (on ``people-occlusion`` the
#: MultiTracker loses sight of the person under a third seen and finds them again from there).
HIDDEN_SHARE = 0.5


@dataclass(frozen=True, eq=False)
class PeopleRun:
    """One sequence of several people tracked together in each mode, and each person alone."""

    spec: SequenceSpec
    visible: np.ndarray  # (T, P) each true person's visible share
    errors: dict[str, np.ndarray]  # mode -> (T, P, 20) metres against the tracked person matched, NaN: none
    ids: dict[str, np.ndarray]  # mode -> (T, P) int, the id matched to each true person, 0: none
    alone: dict[str, list[TrackRun]]  # mode -> each person tracked alone

    @property
    def n_frames(self) -> int:
        return len(self.visible)


def frames_to_run(specs: Sequence[SequenceSpec], modes: Sequence[str] = MODES) -> int:
    """Progress total of :func:`run_suite`: every frame simulated and tracked together and once per person alone."""
    return sum(round(s.duration_s * FPS) * (1 + len(s.people)) for s in specs) * (1 + len(modes))


def match_people(tracked: Sequence[tuple[int, np.ndarray]], truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The tracked people of one frame matched to the true ones, nearest overall.

    Parameters
    ----------
    tracked : sequence of (id, (20, 3) joints)
        The people tracked in the frame; joints NaN where unknown.
    truth : (P, 20, 3)
        The true people's joints.

    Returns
    -------
    errors : (P, 20) float64
        Each true person's joint errors against the tracked person matched to them (metres),
        NaN for one matched to nobody.
    ids : (P,) int64
        The id matched to each true person, 0 for nobody.

    The pairs minimise the sum of the mean joint distances (Hungarian assignment); a tracked
    person without a joint estimate is matched to nobody.
    """
    people = len(truth)
    errors = np.full((people, N_JOINTS), np.nan)
    ids = np.zeros(people, dtype=np.int64)
    if not tracked:
        return errors, ids
    pair_errors = joint_errors(
        np.stack([np.broadcast_to(joints, truth.shape) for _, joints in tracked]),
        np.broadcast_to(truth, (len(tracked),) + truth.shape),
    )  # (tracked, P, 20)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        cost = np.nanmean(pair_errors, axis=2)
    usable = np.flatnonzero(np.isfinite(cost).all(axis=1))
    if not len(usable):
        return errors, ids
    rows, cols = linear_sum_assignment(cost[usable])
    for r, c in zip(rows, cols):
        errors[c] = pair_errors[usable[r], c]
        ids[c] = tracked[usable[r]][0]
    return errors, ids


def run_sequence(
    spec: SequenceSpec,
    *,
    body: BodyModel,
    database: PoseDatabase,
    meshes: Mapping[str, BodyModel],
    modes: Sequence[str] = MODES,
    data_dir: str | Path | None = None,
    progress: Progress | None = None,
) -> PeopleRun:
    """Simulate ``spec`` and each of its people alone, and track them with ``body`` in each mode."""
    recording = simulate_sequence(spec, meshes, data_dir=data_dir, progress=stepper(progress, f"{spec.name}: simulate"))
    alone = [
        simulate_sequence(spec.alone(k), meshes, data_dir=data_dir, progress=stepper(progress, f"{spec.name}: alone"))
        for k in range(len(spec.people))
    ]
    params = TrackerParams(prep=PrepParams(downsample=tracking_downsample(recording.intrinsics)))
    errors, ids, alone_runs = {}, {}, {}
    for mode in modes:
        tracker = MultiTracker(body, database, tracker_params=params, mode=mode)
        errors[mode], ids[mode] = _track_together(tracker, recording, stepper(progress, f"{spec.name}: {mode}"))
        alone_runs[mode] = [
            track_guarded(
                Tracker(body, database, mode=mode, params=params),
                r,
                progress=stepper(progress, f"{spec.name}: {mode} alone"),
            )
            for r in alone
        ]
    assert recording.people_visible is not None  # simulated: ground truth per person
    return PeopleRun(spec=spec, visible=recording.people_visible, errors=errors, ids=ids, alone=alone_runs)


def _track_together(tracker: MultiTracker, recording: Recording, progress) -> tuple[np.ndarray, np.ndarray]:
    """Every frame through the MultiTracker, matched to the true people; a frame on which it raises
    has nobody tracked and the tracker starts over (as :func:`~depthpose.bench.accuracy.track_guarded`)."""
    truth = recording.people_joints
    assert truth is not None
    errors = np.full(truth.shape[:3], np.nan)
    ids = np.zeros(truth.shape[:2], dtype=np.int64)
    for frame in recording:
        try:
            found = tracker.track(frame.depth, recording.intrinsics, recording.background, t=frame.timestamp)
            tracked = [(p.id, p.estimate.joints) for p in found.tracked if p.estimate is not None]
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            log.warning("frame %d: the multi-tracker raised %s: %s", frame.index, type(exc).__name__, exc)
            tracked = []
            tracker.reset()
        errors[frame.index], ids[frame.index] = match_people(tracked, truth[frame.index])
        if progress is not None:
            progress(frame.index + 1)
    return errors, ids


def run_suite(
    specs: Sequence[SequenceSpec],
    *,
    body: BodyModel,
    database: PoseDatabase,
    modes: Sequence[str] = MODES,
    data_dir: str | Path | None = None,
    progress: Progress | None = None,
) -> list[PeopleRun]:
    """Every sequence of ``specs`` (each of several people) in each mode; the split is checked
    first (:func:`~depthpose.bench.suite.check_split`), the meshes loaded once each."""
    single = [s.name for s in specs if not s.others]
    if single:
        raise ValueError(f"`specs` must be sequences of several people, got {single}")
    unknown = [m for m in modes if m not in MODES]
    if unknown or not modes:
        raise ValueError(f"`modes` must be some of {', '.join(MODES)}, got {list(modes)}")
    check_split(specs, database)
    meshes = load_meshes(specs, body=body, data_dir=data_dir)
    return [
        run_sequence(
            spec, body=body, database=database, meshes=meshes, modes=modes, data_dir=data_dir, progress=progress
        )
        for spec in specs
    ]


def hidden_stretch(visible: np.ndarray) -> tuple[int, int] | None:
    """The longest run of frames ``[start, stop)`` in which a person's visible share (T,) is
    under :data:`HIDDEN_SHARE` (or unknown: out of view); None if never."""
    hidden = ~(np.asarray(visible) >= HIDDEN_SHARE)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], hidden.astype(np.int8), [0]])))
    if not len(edges):
        return None
    starts, stops = edges[::2], edges[1::2]
    k = int(np.argmax(stops - starts))
    return int(starts[k]), int(stops[k])


def summarise(runs: Sequence[PeopleRun], *, within_m: float = WITHIN_M) -> list[dict]:
    """The ``people`` part of the accuracy results document: per sequence, person and mode the
    error tracked together and alone (mm, :func:`~depthpose.bench.metrics.error_summary`), their
    ratio, the ids, and the recovery after the longest hidden stretch."""
    out = []
    for run in runs:
        people = []
        for k, person in enumerate(run.spec.people):
            stretch = hidden_stretch(run.visible[:, k])
            reappears = stretch[1] if stretch is not None and stretch[1] < run.n_frames else None
            modes = {}
            for mode, errors in run.errors.items():
                together = error_summary(errors[:, k], within_m=within_m)
                alone_errors = run.alone[mode][k].errors
                assert alone_errors is not None  # simulated: ground truth
                alone = error_summary(alone_errors, within_m=within_m)
                distinct = sorted({int(i) for i in run.ids[mode][:, k] if i})
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", category=RuntimeWarning)
                    frame_errors = np.nanmean(errors[:, k], axis=1)
                modes[mode] = {
                    "together": together.to_dict(),
                    "alone": alone.to_dict(),
                    "ratio": _rounded(together.mean_mm / alone.mean_mm),
                    "ids": distinct,
                    "frames_to_within_after_hidden": None
                    if reappears is None
                    else recovery_frames(frame_errors, start=reappears, threshold_m=within_m),
                    "frame_error_mm": [
                        None if not np.isfinite(v) else round(1000.0 * float(v), 1) for v in frame_errors
                    ],
                }
            people.append(
                {
                    "actor": person.actor.label,
                    "clip": person.clip,
                    "hidden": None
                    if stretch is None
                    else {"from": stretch[0], "to": stretch[1], "reappears": reappears},
                    "visible": [None if not np.isfinite(v) else round(float(v), 3) for v in run.visible[:, k]],
                    "modes": modes,
                }
            )
        out.append(
            {
                "name": run.spec.name,
                "description": run.spec.description,
                "covers": list(run.spec.tags),
                "camera": run.spec.camera,
                "frames": run.n_frames,
                "fps": FPS,
                "people": people,
            }
        )
    return out


def _rounded(value: float) -> float | None:
    return round(float(value), 4) if np.isfinite(value) else None


def markdown(sequences: Sequence[dict]) -> str:
    """The ``people`` part of the results as a Markdown section ('' without such sequences)."""
    if not sequences:
        return ""
    lines = [
        "",
        "## Two people",
        "",
        "Each true person matched frame by frame to a person the MultiTracker tracks (the pairs nearest "
        "overall); mean joint error (mm) tracked together (over the frames with a match; 'no pose': the "
        "frames without) and the same person tracked alone (the same frames and noise without the other), "
        "their ratio, the ids they got, and after the longest "
        f"stretch they are hidden (under {100 * HIDDEN_SHARE:g} % of them seen) the frames from their "
        "reappearance until the error is under 10 cm ('-' never).",
        "",
    ]
    rows = []
    for s in sequences:
        for p in s["people"]:
            hidden = p["hidden"]
            hidden_text = "-" if hidden is None else f"{hidden['from']}-{hidden['to'] - 1}"
            for mode, m in p["modes"].items():
                rows.append(
                    [
                        s["name"],
                        p["actor"],
                        mode,
                        mm_cell(m["together"]["mean_mm"]),
                        str(m["together"]["frames_without_pose"]),
                        mm_cell(m["alone"]["mean_mm"]),
                        "-" if m["ratio"] is None else f"{m['ratio']:.2f}",
                        ", ".join(map(str, m["ids"])) or "-",
                        hidden_text,
                        int_cell(m["frames_to_within_after_hidden"]),
                    ]
                )
    lines += markdown_table(
        [
            "sequence",
            "person",
            "mode",
            "together (mm)",
            "no pose",
            "alone (mm)",
            "together / alone",
            "ids",
            "hidden (frames)",
            "frames to <10 cm after",
        ],
        rows,
        left=3,
    )
    return "\n".join(lines) + "\n"
