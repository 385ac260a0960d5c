"""The accuracy benchmark: the suite through the tracker in each mode (paper Sect. 4, Fig. 5).

:func:`run_suite` simulates every sequence of a suite (:mod:`depthpose.bench.suite`) and
tracks it with each mode of the tracker (``hybrid``, ``local``, ``db``: the paper's
ablation); :func:`summarise` turns the runs into the results document (standard JSON):
per sequence and overall, per mode, the error summary (:func:`~depthpose.bench.metrics.error_summary`)
and the voting split; per sequence the feature check of the geodesic extrema
(:func:`~depthpose.bench.metrics.feature_check`); for the sequences with an injected loss,
the recovery.  The sequences on the tracking model's own body (the inverse crime,
:attr:`~depthpose.bench.suite.SequenceSpec.own_body`) are pooled apart from those on other
bodies, and per actor mesh.  :func:`markdown` writes its tables, :mod:`depthpose.bench.plots`
its figures.

The extrema do not depend on the mode (the features stage sees the same frames), so the
feature check uses the extrema of the first mode run.
"""

from __future__ import annotations

import functools
import logging
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from depthpose.bench.common import Progress, int_cell, markdown_table, mm_cell, stepper
from depthpose.bench.metrics import (
    FEATURE_RADIUS_M,
    WITHIN_M,
    VisibilityParams,
    end_effector_visibility,
    error_summary,
    feature_check,
    recovery_frames,
)
from depthpose.bench.suite import FPS, TRACKING_MESH, SequenceSpec, check_split, simulate_sequence, tracking_downsample
from depthpose.body import BodyModel, load_body_model
from depthpose.recording import Recording
from depthpose.skeleton import END_EFFECTOR_INDEX, END_EFFECTORS, JOINT_NAMES, N_JOINTS, TRACKING_STATES
from depthpose.tracker.database import PoseDatabase
from depthpose.tracker.evaluate import TrackRun, joint_errors
from depthpose.tracker.preprocess import PrepParams
from depthpose.tracker.tracker import MODES, STAGES, PoseEstimate, Tracker, TrackerParams

log = logging.getLogger(__name__)

#: Version of the results document; bumped on every change of its layout (3: ``people``, the
#: two-person sequences, :func:`depthpose.bench.people.summarise`).
RESULTS_FORMAT = 3

#: The two kinds of body the results pool apart, as the document names them.
BODIES: tuple[str, ...] = ("other", "own")

#: The ``winner`` of a frame on which the tracker raised (:func:`track_guarded`).
TRACKER_ERROR = "error"


@dataclass(frozen=True, eq=False)
class SequenceRun:
    """One sequence simulated and tracked in each mode."""

    spec: SequenceSpec
    counted: np.ndarray  # (T,) bool, frames in the accuracy figures (not a garbage frame)
    runs: dict[str, TrackRun]  # mode -> the tracker's run, with its (T, 20) errors
    end_effectors: np.ndarray  # (T, 5, 3) true end effectors, camera frame, metres
    visible: np.ndarray  # (T, 5) bool, end_effector_visibility
    visibility: VisibilityParams  # what "visible" meant

    @property
    def n_frames(self) -> int:
        return len(self.counted)


def frames_to_run(specs: Sequence[SequenceSpec], modes: Sequence[str] = MODES) -> int:
    """Progress total of :func:`run_suite`: every frame simulated once and tracked per mode."""
    return sum(round(s.duration_s * FPS) for s in specs) * (1 + len(modes))


def run_sequence(
    spec: SequenceSpec,
    *,
    body: BodyModel,
    database: PoseDatabase,
    meshes: Mapping[str, BodyModel],
    modes: Sequence[str] = MODES,
    data_dir: str | Path | None = None,
    visibility: VisibilityParams = VisibilityParams(),
    progress: Progress | None = None,
) -> SequenceRun:
    """Simulate ``spec`` (its actor's mesh from ``meshes``) and track it with ``body`` in each mode."""
    step = stepper(progress, f"{spec.name}: simulate")
    recording = simulate_sequence(spec, meshes, data_dir=data_dir, progress=step)
    counted = np.ones(len(recording), dtype=bool)
    if spec.loss is not None and spec.loss.kind == "garbage":
        counted[spec.loss.frame] = False
    params = TrackerParams(prep=PrepParams(downsample=tracking_downsample(recording.intrinsics)))
    runs = {}
    for mode in modes:
        tracker = Tracker(body, database, mode=mode, params=params)
        runs[mode] = track_guarded(tracker, recording, progress=stepper(progress, f"{spec.name}: {mode}"))
    end_effectors = recording.joints[:, END_EFFECTOR_INDEX].astype(np.float64)
    visible = end_effector_visibility(
        recording.depth, recording.background, recording.intrinsics, end_effectors, params=visibility
    )
    return SequenceRun(
        spec=spec, counted=counted, runs=runs, end_effectors=end_effectors, visible=visible, visibility=visibility
    )


def track_guarded(tracker: Tracker, recording: Recording, *, progress: Callable[[int], None] | None = None) -> TrackRun:
    """:func:`~depthpose.tracker.evaluate.track_recording`, surviving a frame on which the tracker raises.

    A benchmark of 4,000 frames should report a failing frame, not die on it: such a frame
    gets an estimate without a pose whose ``winner`` is :data:`TRACKER_ERROR` and whose note
    holds the exception; the tracker is then reset, as a service restarting its tracker would.
    """
    tracker.reset()
    estimates = []
    for frame in recording:
        try:
            estimates.append(tracker.track(frame.depth, recording.intrinsics, recording.background))
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            log.warning("frame %d: the tracker raised %s: %s", frame.index, type(exc).__name__, exc)
            estimates.append(_error_estimate(f"tracker raised {type(exc).__name__}: {exc}"))
            tracker.reset()
        if progress is not None:
            progress(frame.index + 1)
    errors = joint_errors(np.stack([e.joints for e in estimates]), recording.joints) if recording.has_joints else None
    return TrackRun(estimates=estimates, errors=errors)


def _error_estimate(note: str) -> PoseEstimate:
    return PoseEstimate(
        joints=np.full((N_JOINTS, 3), np.nan),
        states=(TRACKING_STATES[0],) * N_JOINTS,
        winner=TRACKER_ERROR,
        has_person=False,
        timings_ms=dict.fromkeys(STAGES + ("total",), 0.0),
        extrema5=np.zeros((0, 3)),
        extrema20=np.zeros((0, 3)),
        note=note,
    )


def load_meshes(
    specs: Sequence[SequenceSpec], *, body: BodyModel, data_dir: str | Path | None = None
) -> dict[str, BodyModel]:
    """The unscaled body model of every mesh the people of ``specs`` use, by name, each loaded once
    (:func:`~depthpose.body.load_body_model`; ``body``, unscaled, is one of them)."""
    meshes: dict[str, BodyModel] = {body.name: body}
    for mesh in dict.fromkeys(p.actor.mesh for s in specs for p in s.people):
        if mesh not in meshes:
            meshes[mesh] = load_body_model(data_dir, mesh)
    return meshes


def run_suite(
    specs: Sequence[SequenceSpec],
    *,
    body: BodyModel,
    database: PoseDatabase,
    modes: Sequence[str] = MODES,
    data_dir: str | Path | None = None,
    progress: Progress | None = None,
) -> list[SequenceRun]:
    """Every sequence of ``specs`` in each mode; the split is checked first (:func:`check_split`).

    The actors' meshes are loaded once each (:func:`load_meshes`).
    """
    if not specs:
        raise ValueError("`specs` is empty: no sequence to run")
    unknown = [m for m in modes if m not in MODES]
    if unknown or not modes:
        raise ValueError(f"`modes` must be some of {', '.join(MODES)}, got {list(modes)}")
    several = [s.name for s in specs if s.others]
    if several:
        raise ValueError(f"sequences of several people go through depthpose.bench.people.run_suite, got {several}")
    check_split(specs, database)
    meshes = load_meshes(specs, body=body, data_dir=data_dir)
    runs = []
    for spec in specs:
        runs.append(
            run_sequence(
                spec,
                body=body,
                database=database,
                meshes=meshes,
                modes=modes,
                data_dir=data_dir,
                progress=progress,
            )
        )
        log.info(
            "%s: %s",
            spec.name,
            ", ".join(
                f"{m} {error_summary(r.errors, counted=runs[-1].counted).mean_mm:.0f} mm"
                for m, r in runs[-1].runs.items()
            ),
        )
    return runs


# ----------------------------------------------------------------------------- the results document


def summarise(
    runs: Sequence[SequenceRun],
    *,
    suite_name: str,
    database: PoseDatabase,
    people: Sequence[dict] = (),
    within_m: float = WITHIN_M,
    radius_m: float = FEATURE_RADIUS_M,
) -> dict:
    """The results document of a suite run (standard JSON values, lengths in mm).

    ``people``: the two-person sequences of the run, summarised by
    :func:`depthpose.bench.people.summarise` (and written out by :func:`depthpose.bench.people.markdown`).

    ``overall`` pools the frames of the sequences without an injected loss, per kind of body
    (:data:`BODIES`: ``other`` than the tracking model's, its ``own``; ``all`` when the run has
    both; ``None`` for a kind without such sequences); ``by_actor`` pools them per actor mesh
    (the own body apart); ``by_cover`` pools, per kind of body and tag of the suite, the frames
    of the sequences carrying it.  ``hardest_sequence`` is the hybrid's worst sequence without
    a loss on other bodies (on the own body if the run has no other).
    """
    if not runs:
        raise ValueError("`runs` is empty: nothing to summarise")
    modes = list(runs[0].runs)
    visibility = runs[0].visibility
    sequences = [_sequence_result(r, within_m=within_m, radius_m=radius_m) for r in runs]
    rows = {s["name"]: s for s in sequences}
    pool = functools.partial(_pooled, modes=modes, within_m=within_m, radius_m=radius_m)
    bodies = {kind: [r for r in runs if r.spec.own_body == (kind == "own")] for kind in BODIES}
    overall = {kind: _overall(group, rows, pool) for kind, group in bodies.items()}
    overall["all"] = _overall(runs, rows, pool) if all(bodies.values()) else None
    plain = [r for r in runs if r.spec.loss is None]
    by_actor = {
        key: pool([r for r in plain if _actor_key(r.spec) == key])
        for key in dict.fromkeys(_actor_key(r.spec) for r in plain)
    }
    by_cover = {
        kind: {t: pool([r for r in group if t in r.spec.tags]) for t in sorted({t for r in group for t in r.spec.tags})}
        for kind, group in bodies.items()
        if group
    }
    headline = [rows[r.spec.name] for r in plain if not r.spec.own_body] or [rows[r.spec.name] for r in plain]
    key = "hybrid" if "hybrid" in modes else modes[0]
    hardest = None
    if headline:
        hardest = max(headline, key=lambda s: _or(s["modes"][key]["mean_mm"], -1.0))["name"]
    return {
        "format": RESULTS_FORMAT,
        "suite": suite_name,
        "modes": modes,
        "frames": sum(r.n_frames for r in runs),
        "database": {
            "poses": len(database),
            "clips": list(database.clips),
            "threshold_m": database.threshold,
            "body_model": database.body_model,
        },
        "params": {
            "within_m": within_m,
            "feature_radius_m": radius_m,
            "visibility": {
                "window_px": visibility.window_px,
                "in_front_m": visibility.in_front_m,
                "behind_m": visibility.behind_m,
                "background_m": visibility.background_m,
            },
        },
        "joint_names": list(JOINT_NAMES),
        "end_effectors": list(END_EFFECTORS),
        "overall": overall,
        "by_actor": by_actor,
        "by_cover": by_cover,
        "hardest_sequence": hardest,
        "sequences": sequences,
        "people": list(people),
    }


def _actor_key(spec: SequenceSpec) -> str:
    """The group of :func:`summarise`'s ``by_actor``: the mesh, or the own body's label."""
    return spec.actor.label if spec.own_body else spec.actor.mesh


def _or(value: float | None, default: float) -> float:
    return default if value is None else value


def _overall(runs: Sequence[SequenceRun], rows: dict[str, dict], pool) -> dict | None:
    """The pooled summary of the runs without an injected loss, with each mode's worst frame."""
    plain = [r for r in runs if r.spec.loss is None]
    if not plain:
        return None
    out = pool(plain)
    out["worst"] = {}
    for mode in out["modes"]:
        row = max((rows[r.spec.name] for r in plain), key=lambda s: _or(s["modes"][mode]["worst_frame_mm"], -1.0))
        out["worst"][mode] = {
            "sequence": row["name"],
            "frame": row["modes"][mode]["worst_frame"],
            "mm": row["modes"][mode]["worst_frame_mm"],
        }
    return out


def _sequence_result(run: SequenceRun, *, within_m: float, radius_m: float) -> dict:
    spec = run.spec
    first = next(iter(run.runs.values()))
    modes = {}
    for mode, track in run.runs.items():
        summary = error_summary(track.errors, counted=run.counted, within_m=within_m).to_dict()
        summary["voting"] = _rounded(
            TrackRun([e for e, c in zip(track.estimates, run.counted) if c], None).winner_shares()
        )
        summary["median_ms"] = round(track.stage_medians_ms()["total"], 2)
        frame_mm = 1000.0 * _frame_errors(track)
        summary["frame_error_mm"] = [None if not np.isfinite(v) else round(float(v), 1) for v in frame_mm]
        summary["winners"] = [e.winner for e in track.estimates]
        summary["tracker_errors"] = [
            {"frame": k, "note": e.note} for k, e in enumerate(track.estimates) if e.winner == TRACKER_ERROR
        ]
        modes[mode] = summary
    check = feature_check(
        [e.extrema5 for e in first.estimates], run.end_effectors, run.visible & run.counted[:, None], radius_m=radius_m
    )
    result = {
        "name": spec.name,
        "description": spec.description,
        "covers": list(spec.tags),
        "clip": spec.clip,
        "camera": spec.camera,
        "actor": spec.actor.label,
        "mesh": spec.actor.mesh,
        "height_m": spec.actor.height_m,
        "own_body": spec.own_body,
        "heavy_noise": spec.heavy_noise,
        "turn_deg": spec.placement.turn_deg,
        "frames": run.n_frames,
        "counted_frames": int(run.counted.sum()),
        "fps": FPS,
        "loss": None,
        "modes": modes,
        "feature_check": check.to_dict(),
    }
    if spec.loss is not None:
        result["loss"] = _recovery(run, within_m=within_m)
    return result


def _frame_errors(track: TrackRun) -> np.ndarray:
    """(T,) mean joint error per frame, metres; NaN without a pose (and no warning about it)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        return np.nanmean(track.errors, axis=1)


def _recovery(run: SequenceRun, *, within_m: float) -> dict:
    loss = run.spec.loss
    out = {
        "kind": loss.kind,
        "at_s": loss.at_s,
        "skip_s": loss.skip_s,
        "frame": loss.frame,
        "first_clean_frame": loss.first_clean_frame,
        "modes": {},
    }
    for mode, track in run.runs.items():
        frame_errors = _frame_errors(track)
        before = frame_errors[: loss.frame]
        pre = float(np.nanmedian(before)) if np.isfinite(before).any() else float("nan")
        out["modes"][mode] = {
            "pre_loss_median_mm": None if not np.isfinite(pre) else round(1000.0 * pre, 1),
            "frames_to_within": recovery_frames(frame_errors, start=loss.first_clean_frame, threshold_m=within_m),
            "frames_to_pre_loss": (
                recovery_frames(frame_errors, start=loss.first_clean_frame, threshold_m=pre)
                if np.isfinite(pre)
                else None
            ),
            "loss_frame_winner": track.estimates[loss.frame].winner,
            "loss_frame_note": track.estimates[loss.frame].note,
        }
    return out


def _pooled(runs: Sequence[SequenceRun], *, modes: Sequence[str], within_m: float, radius_m: float) -> dict:
    """Error summaries, voting split and feature check over the frames of several sequences."""
    counted = np.concatenate([r.counted for r in runs])
    out = {"sequences": [r.spec.name for r in runs], "frames": int(counted.sum()), "modes": {}}
    for mode in modes:
        errors = np.concatenate([r.runs[mode].errors for r in runs])
        summary = error_summary(errors, counted=counted, within_m=within_m).to_dict()
        del summary["worst_frame"]  # an index into the pooled frames means nothing
        summary["voting"] = _rounded(
            TrackRun([e for r in runs for e, c in zip(r.runs[mode].estimates, r.counted) if c], None).winner_shares()
        )
        out["modes"][mode] = summary
    first = [next(iter(r.runs.values())) for r in runs]
    check = feature_check(
        [e.extrema5 for f in first for e in f.estimates],
        np.concatenate([r.end_effectors for r in runs]),
        np.concatenate([r.visible & r.counted[:, None] for r in runs]),
        radius_m=radius_m,
    )
    out["feature_check"] = check.to_dict()
    return out


def _rounded(shares: dict[str, float]) -> dict[str, float]:
    return {k: round(v, 4) for k, v in shares.items()}


# ----------------------------------------------------------------------------- Markdown

#: Headings of the kinds of body (the keys of the document's ``overall``).
_BODY_TITLES = {
    "other": "other bodies than the tracking model's",
    "own": f"the tracking model's own body ({TRACKING_MESH}: the inverse crime)",
    "all": "every sequence",
}
#: Short names of the kinds of body, for table rows and the command's summary.
BODY_SHORT = {"other": "other bodies", "own": "own body", "all": "every sequence"}

#: Short joint names for the wide per-joint table.
_SHORT = {
    "HipCenter": "HipC",
    "Spine": "Spine",
    "ShoulderCenter": "ShC",
    "Head": "Head",
    "ShoulderLeft": "ShL",
    "ElbowLeft": "ElL",
    "WristLeft": "WrL",
    "HandLeft": "HaL",
    "ShoulderRight": "ShR",
    "ElbowRight": "ElR",
    "WristRight": "WrR",
    "HandRight": "HaR",
    "HipLeft": "HipL",
    "KneeLeft": "KnL",
    "AnkleLeft": "AnL",
    "FootLeft": "FoL",
    "HipRight": "HipR",
    "KneeRight": "KnR",
    "AnkleRight": "AnR",
    "FootRight": "FoR",
}


def markdown(results: dict, *, header: str = "") -> str:
    """The results document as Markdown tables (``header`` goes first: command, date, machine)."""
    modes = results["modes"]
    sequences = results["sequences"]
    lines = [f"# Accuracy: the {results['suite']} suite", ""]
    if header:
        lines += [header, ""]
    db = results["database"]
    lines += [
        f"{len(sequences)} sequences, {results['frames']} frames at 30 fps; modes {', '.join(modes)}. "
        f"Pose database: {db['poses']} poses of {db['body_model']} from {len(db['clips'])} clips "
        f"(threshold {db['threshold_m']:g} m), none of them in the suite. Errors are Euclidean "
        f"distances of the 20 joints to the actor's true joints; 'within 10 cm' is the share of "
        f"all joint estimates (frames x 20) within {100 * results['params']['within_m']:g} cm, a "
        f"frame without a pose counting as 20 misses."
    ]
    overall = {kind: p for kind, p in results["overall"].items() if p is not None}
    for kind, pooled in overall.items():
        lines += [
            "",
            f"## Overall, {_BODY_TITLES[kind]} ({len(pooled['sequences'])} sequences without an "
            f"injected loss, {pooled['frames']} frames)",
            "",
        ]
        rows = []
        for mode in modes:
            m, w = pooled["modes"][mode], pooled["worst"][mode]
            rows.append(
                [
                    mode,
                    mm_cell(m["mean_mm"]),
                    mm_cell(m["median_frame_mm"]),
                    _pct(m["within_share"]),
                    str(m["frames_without_pose"]),
                    f"{w['sequence']} #{w['frame']}: {mm_cell(w['mm'])}",
                    _votes(m["voting"]),
                ]
            )
        lines += markdown_table(
            [
                "mode",
                "mean (mm)",
                "median frame (mm)",
                "within 10 cm",
                "no pose",
                "worst frame (mm)",
                "won by local / database",
            ],
            rows,
        )
    if overall:
        kinds = [k for k in BODIES if k in overall]
        label = (lambda m, k: f"{m} ({k})") if len(kinds) > 1 else (lambda m, k: m)  # noqa: E731
        lines += ["", "Per joint, mean error (mm):", ""]
        lines += markdown_table(
            ["joint"] + [label(m, k) for k in kinds for m in modes],
            [
                [j] + [mm_cell(overall[k]["modes"][m]["per_joint_mm"][j]) for k in kinds for m in modes]
                for j in results["joint_names"]
            ],
        )
    if results["by_actor"]:
        lines += [
            "",
            "## Per actor",
            "",
            "Sequences without an injected loss, pooled per mesh (statures and "
            "proportions as in the per-sequence table); the tracking model's own body apart.",
            "",
        ]
        lines += markdown_table(
            ["actor", "sequences", "frames"] + [f"{m} (mm)" for m in modes] + [f"{m} <10 cm" for m in modes],
            [
                [key, str(len(p["sequences"])), str(p["frames"])]
                + [mm_cell(p["modes"][m]["mean_mm"]) for m in modes]
                + [_pct(p["modes"][m]["within_share"]) for m in modes]
                for key, p in results["by_actor"].items()
            ],
        )
    failures = [
        f"{s['name']} ({m}): frame {e['frame']}: {e['note']}"
        for s in sequences
        for m in modes
        for e in s["modes"][m]["tracker_errors"]
    ]
    if failures:
        lines += [
            "",
            f"**The tracker raised on {len(failures)} frame(s)** (counted as frames without a pose; "
            "the tracker was reset after each):",
            "",
        ] + [f"- {f}" for f in failures]
    lines += [
        "",
        "## Per sequence",
        "",
        "Mean joint error (mm) and share of joints within 10 cm per mode; the hybrid's voting split.",
        "",
    ]
    rows = [
        [s["name"], s["description"], str(s["counted_frames"])]
        + [mm_cell(s["modes"][m]["mean_mm"]) for m in modes]
        + [_pct(s["modes"][m]["within_share"]) for m in modes]
        + [_votes(s["modes"][modes[0]]["voting"])]
        for s in sequences
    ]
    lines += markdown_table(
        ["sequence", "what", "frames"]
        + [f"{m} (mm)" for m in modes]
        + [f"{m} <10 cm" for m in modes]
        + [f"{modes[0]}: local / database"],
        rows,
        left=2,
    )
    lines += ["", "Worst frame per mode (frame index: mean joint error in mm):", ""]
    lines += markdown_table(
        ["sequence"] + modes,
        [
            [s["name"]]
            + [f"#{s['modes'][m]['worst_frame']}: {mm_cell(s['modes'][m]['worst_frame_mm'])}" for m in modes]
            for s in sequences
        ],
    )
    lines += ["", f"Per joint, mean error (mm), mode {modes[0]} (every mode: `results.json`):", ""]
    lines += markdown_table(
        ["sequence"] + [_SHORT[j] for j in results["joint_names"]],
        [
            [s["name"]] + [mm_cell(s["modes"][modes[0]]["per_joint_mm"][j]) for j in results["joint_names"]]
            for s in sequences
        ],
    )
    radius = results["params"]["feature_radius_m"]
    lines += [
        "",
        "## Feature check (paper Sect. 4)",
        "",
        f"Frames in which all five end effectors are visible (the true joint projects onto the body in "
        f"the depth image, not hidden behind a nearer surface); per end effector the share of those "
        f"frames in which one of the first five geodesic extrema lies within {radius:g} m of it, and the "
        f"share in which the five extrema match the five end effectors one to one, each within "
        f"{radius:g} m. Paper: 3,992 such frames of 7,900, 'a large majority' pass.",
        "",
    ]
    names = results["end_effectors"]
    rows = [
        [s["name"], str(s["feature_check"]["frames"])]
        + [_pct(s["feature_check"]["per_end_effector"][n]) for n in names]
        + [_pct(s["feature_check"]["all_five_share"])]
        for s in sequences
    ]
    for kind, pooled in overall.items():
        fc = pooled["feature_check"]
        rows.append(
            [f"**overall, {BODY_SHORT[kind]}**", str(fc["frames"])]
            + [_pct(fc["per_end_effector"][n]) for n in names]
            + [_pct(fc["all_five_share"])]
        )
    lines += markdown_table(["sequence", "frames all 5 visible"] + names + ["all five"], rows)
    losses = [s for s in sequences if s["loss"] is not None]
    if losses:
        lines += [
            "",
            "## Recovery after an injected loss",
            "",
            "Frames after the loss (the first frame after a garbage frame, the first frame after a jump) "
            "until the mean joint error is under 10 cm, and until it is back to the median error of the "
            "frames before the loss; '-' never within the sequence.",
            "",
        ]
        rows = []
        for s in losses:
            loss = s["loss"]
            what = f"{loss['kind']} at frame {loss['frame']}" + (
                f" ({loss['skip_s']:g} s cut)" if loss["kind"] == "jump" else ""
            )
            for m in modes:
                r = loss["modes"][m]
                rows.append(
                    [
                        s["name"],
                        what,
                        m,
                        mm_cell(r["pre_loss_median_mm"]),
                        int_cell(r["frames_to_within"]),
                        int_cell(r["frames_to_pre_loss"]),
                        r["loss_frame_winner"],
                    ]
                )
        lines += markdown_table(
            [
                "sequence",
                "loss",
                "mode",
                "before (median mm)",
                "frames to <10 cm",
                "frames to pre-loss level",
                "loss frame won by",
            ],
            rows,
            left=3,
        )
    lines += [
        "",
        "## By what the sequences cover",
        "",
        "Mean joint error (mm) over the frames of the sequences "
        "with each tag (see `depthpose.bench.suite`), on other bodies and on the tracking model's own "
        "body apart.",
        "",
    ]
    rows = [
        [kind, tag, str(len(c["sequences"])), str(c["frames"])]
        + [mm_cell(c["modes"][m]["mean_mm"]) for m in modes]
        + [_pct(c["modes"][m]["within_share"]) for m in modes]
        for kind, tags in results["by_cover"].items()
        for tag, c in tags.items()
    ]
    lines += markdown_table(
        ["bodies", "covers", "sequences", "frames"] + [f"{m} (mm)" for m in modes] + [f"{m} <10 cm" for m in modes],
        rows,
        left=2,
    )
    return "\n".join(lines) + "\n"


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.0f}%"


def _votes(voting: dict[str, float]) -> str:
    return f"{_pct(voting.get('local', 0.0))} / {_pct(voting.get('database', 0.0))}"
