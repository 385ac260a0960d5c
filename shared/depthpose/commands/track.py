"""``depthpose track``: run the tracker over a recording (or any source) and write per-frame results."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from depthpose._jit import compile_notice
from depthpose.body import load_body_model
from depthpose.cli import CommandError, add_data_option, check_output, positive_float
from depthpose.recording import Recording, RecordingError
from depthpose.skeleton import JOINT_NAMES
from depthpose.sources.base import SourceError
from depthpose.sources.collect import collect_recording, load_background
from depthpose.sources.spec import SYNTAX, SourceOptions, open_source, parse_plugin_options, parse_spec
from depthpose.tracker.database import DatabaseFormatError, PoseDatabase
from depthpose.tracker.database_build import load_or_build_default_database
from depthpose.tracker.evaluate import track_people, track_recording
from depthpose.tracker.multi import MAX_PEOPLE, MultiFrame, MultiParams, MultiTracker
from depthpose.tracker.preprocess import PrepParams
from depthpose.tracker.tracker import MODES, Tracker, TrackerParams

#: 2: frames carry `orientations` (quaternions, bone lengths, joint offsets); 1 did not.
RESULT_FORMAT = 2


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "track",
        help="track the body in a recording or a source",
        description="Run the hybrid tracker (or one of its halves) over every frame of a recording "
        "and write per frame the 20 joints (camera frame, metres), their tracking states, "
        "the winning hypothesis, the stage timings and the geodesic extrema. With ground "
        "truth in the recording, the joint errors too, and a summary line. SPEC is a recording "
        f"REC.npz or any source ({SYNTAX}; docs/cameras.md), read to its end or for --seconds.",
    )
    parser.add_argument("recording", metavar="SPEC", help="a recording REC.npz, or a source SPEC")
    parser.add_argument(
        "--background",
        type=Path,
        metavar="FILE",
        help="the empty scene from a background file (depthpose record --background) instead of the recording's",
    )
    parser.add_argument("--seconds", type=positive_float, metavar="S", help="a source: track only its first S seconds")
    parser.add_argument(
        "--plugin-option", nargs="+", default=[], metavar="KEY=VALUE", help="options of a plug-in source"
    )
    parser.add_argument(
        "--mode",
        default="hybrid",
        choices=MODES,
        help="hybrid (default), local (local optimisation only) or db (database lookup only)",
    )
    parser.add_argument(
        "--db",
        type=Path,
        metavar="DB",
        help="pose database (default: the default database, "
        "built on first use from the clips outside the evaluation split)",
    )
    parser.add_argument(
        "--downsample",
        type=int,
        default=None,
        metavar="K",
        help="work on K x K blocks of pixels (default: 2 for images wider than 320, else 1)",
    )
    parser.add_argument(
        "--person",
        type=int,
        metavar="K",
        help="several people in view: track the K-th nearest (0: the nearest), the others and the room left "
        "out (depthpose.tracker.people; the floor from the background or the first frame)",
    )
    parser.add_argument(
        "--max-people",
        type=int,
        metavar="N",
        help="several people in view: follow them as the services do (ids kept over the frames, the N nearest "
        "tracked, 1-6) and write each tracked person's pose per frame (`people`, `poses`); the frame's own "
        "fields are the nearest tracked person's",
    )
    parser.add_argument("--out", required=True, type=Path, metavar="RESULT.json")
    add_data_option(parser)
    parser.set_defaults(func=run)


def load_database(path: Path | None, data_dir, body) -> PoseDatabase:
    """The pose database at ``path``, or the default one (built and cached when missing)."""
    try:
        if path is not None:
            return PoseDatabase.load(path)
        return load_or_build_default_database(body, data_dir=data_dir)
    except (FileNotFoundError, DatabaseFormatError) as exc:
        raise CommandError(str(exc)) from None


def read_source(
    spec: str, *, seconds: float | None, background: Path | None, data_dir, plugin_options: list[str] | None = None
) -> Recording:
    """The frames of a SPEC as a recording (a ``.npz`` as it is), with the background file's
    empty scene if given; every failure a :class:`CommandError` of one line."""
    try:
        parsed = parse_spec(spec)
        if parsed.kind == "recording" and seconds is None:
            assert parsed.target is not None
            recording = Recording.load(parsed.target)
        else:
            options = SourceOptions(data_dir=data_dir, plugin_options=parse_plugin_options(plugin_options or []))
            source = open_source(parsed, options)
            try:
                recording = collect_recording(source, seconds=seconds, meta={"source": spec})
            finally:
                source.close()
        if background is not None:
            recording = dataclasses.replace(recording, background=load_background(background, recording.intrinsics))
    except (FileNotFoundError, RecordingError, SourceError) as exc:
        raise CommandError(str(exc)) from None
    return recording


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    check_output(args.out)
    recording = read_source(
        args.recording,
        seconds=args.seconds,
        background=args.background,
        data_dir=args.data,
        plugin_options=args.plugin_option,
    )
    if args.person is not None and args.max_people is not None:
        raise CommandError("give --person or --max-people, not both")
    if args.max_people is not None and not 1 <= args.max_people <= MAX_PEOPLE:
        raise CommandError(f"--max-people must be 1-{MAX_PEOPLE}, got {args.max_people}")
    if args.person is not None:
        from depthpose.tracker.people import person_only

        try:
            recording = person_only(recording, args.person)
        except ValueError as exc:
            raise CommandError(f"--person: {exc}") from None
    downsample = args.downsample or (2 if recording.intrinsics.width > 320 else 1)
    if downsample < 1:
        raise CommandError(f"--downsample must be >= 1, got {downsample}")
    body = load_body_model(args.data)
    database = load_database(args.db, args.data, body)
    params = TrackerParams(prep=PrepParams(downsample=downsample))
    notice = (
        "track: first run: numba compiles the tracker's kernels (tens of seconds; cached in the depthpose cache "
        "for the next runs)"
    )
    with (
        tqdm(total=len(recording), desc=f"track ({args.mode})", unit="frame", disable=None) as bar,
        compile_notice(lambda text: tqdm.write(text, file=sys.stderr), notice),
    ):
        progress = lambda done: bar.update(done - bar.n)  # noqa: E731
        if args.max_people is None:
            run_ = track_recording(Tracker(body, database, mode=args.mode, params=params), recording, progress=progress)
            people = None
        else:
            multi = MultiTracker(
                body, database, params=MultiParams(max_people=args.max_people), tracker_params=params, mode=args.mode
            )
            run_, people = track_people(multi, recording, progress=progress)
    result = _result_document(args, recording, run_, people)
    try:
        args.out.write_text(json.dumps(result, indent=1, allow_nan=False))
    except OSError as exc:  # taken away during the work
        raise CommandError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    summary = result["summary"]
    line = (
        f"tracked {summary['frames']} frames ({args.mode}): person found in {summary['frames_with_person']}, "
        f"median {summary['median_ms_per_frame']:.1f} ms/frame"
    )
    if summary.get("mean_joint_error_mm") is not None:
        line += f", mean joint error {summary['mean_joint_error_mm']:.1f} mm"
    print(line + f"; wrote {args.out}")
    return 0


def _finite(value) -> float | None:
    return None if value is None or not math.isfinite(value) else round(float(value), 2)


def _points(array: np.ndarray) -> list:
    return [[None if not math.isfinite(c) else round(float(c), 5) for c in p] for p in np.asarray(array)]


def _people_rows(frame: MultiFrame, truth: np.ndarray | None) -> dict:
    """The people of one frame in a result: who is in view, each tracked person's pose and, with
    ground truth per person, each true person matched (:func:`depthpose.bench.people.match_people`)."""
    row: dict = {
        "person": frame.tracked[0].id if frame.tracked else 0,
        "people": [{"id": p.id, "state": p.state, "position": _points(p.place[None])[0]} for p in frame.in_view.people],
        "events": [{"kind": kind, "person": person} for kind, person in frame.events],
        "poses": {
            str(p.id): {
                "joints": _points(p.estimate.joints),
                "states": list(p.estimate.states),
                "winner": p.estimate.winner,
            }
            for p in frame.tracked
            if p.estimate is not None
        },
    }
    if truth is not None:
        from depthpose.bench.people import match_people

        tracked = [(p.id, p.estimate.joints) for p in frame.tracked if p.estimate is not None and p.estimate.has_person]
        errors, ids = match_people(tracked, truth)
        row["true_people"] = [
            {"id": int(i), "mean_joint_error_mm": _finite(1000 * float(np.nanmean(e))) if i else None}
            for e, i in zip(errors, ids)
        ]
    return row


def _result_document(args, recording: Recording, run_, people: list[MultiFrame] | None = None) -> dict:
    frames = []
    for k, est in enumerate(run_.estimates):
        row = {
            "index": k,
            "timestamp": float(recording.timestamps[k]),
            "has_person": est.has_person,
            "winner": est.winner,
            "joints": _points(est.joints),
            "states": list(est.states),
            "timings_ms": {s: round(v, 3) for s, v in est.timings_ms.items()},
            "extrema5": _points(est.extrema5),
            "extrema20": _points(est.extrema20),
            "view_angle_deg": _finite(math.degrees(est.view_angle)) if math.isfinite(est.view_angle) else None,
            "note": est.note,
            # Joint orientations with the person's bone lengths (docs/messages.md, "Orientations").
            "orientations": None if est.orientations is None else est.orientations.to_dict(),
        }
        if run_.errors is not None:
            row["joint_error_mm"] = [_finite(1000 * e) for e in run_.errors[k]]
            row["mean_joint_error_mm"] = _finite(1000 * np.nanmean(run_.errors[k])) if est.has_person else None
        if people is not None:
            truth = None if recording.people_joints is None else recording.people_joints[k]
            row.update(_people_rows(people[k], truth))
        frames.append(row)
    summary = {
        "frames": len(run_.estimates),
        "frames_with_person": sum(e.has_person for e in run_.estimates),
        "median_ms_per_frame": run_.stage_medians_ms()["total"],
        "median_stage_ms": run_.stage_medians_ms(),
        "winner_shares": run_.winner_shares(),
    }
    if run_.errors is not None:
        with np.errstate(all="ignore"):
            summary["mean_joint_error_mm"] = _finite(1000 * np.nanmean(run_.errors))
            summary["per_joint_error_mm"] = {
                n: _finite(1000 * e) for n, e in zip(JOINT_NAMES, np.nanmean(run_.errors, axis=0))
            }
    return {
        "format": RESULT_FORMAT,
        "recording": str(args.recording),
        "mode": args.mode,
        "joint_names": list(JOINT_NAMES),
        "intrinsics": recording.intrinsics.to_dict(),
        "summary": summary,
        "frames": frames,
    }
