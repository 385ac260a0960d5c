"""``depthpose db build|info``: build a pose database from the CMU clips, describe one (paper Sect. 2)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from depthpose.cli import CommandError, add_data_option, check_output, positive_float
from depthpose.tracker import database as dbm
from depthpose.tracker import database_build as dbb


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "db",
        help="build or describe a pose database",
        description="The pose database (paper Sect. 2): normalised mocap poses, greedily "
        "sampled, indexed by their five end effectors.",
    )
    actions = parser.add_subparsers(dest="db_action", metavar="ACTION", required=True)

    build = actions.add_parser(
        "build",
        help="build a database from CMU clips",
        description="Retarget CMU clips onto the body model, resample them, normalise every "
        "pose and keep a greedy truncated sample. Clip names like 02_01 are "
        "<data>/cmu-asfamc/02_01.amc with the skeleton 02.asf.",
    )
    build.add_argument("--clips", nargs="+", metavar="NAME", help="clips to use (default: all clips found)")
    build.add_argument(
        "--exclude",
        nargs="*",
        metavar="NAME",
        default=list(dbb.EVALUATION_CLIPS),
        help="clips to leave out (default: the evaluation clips "
        f"{' '.join(dbb.EVALUATION_CLIPS)}; give --exclude alone for none)",
    )
    build.add_argument(
        "--threshold",
        type=positive_float,
        metavar="M",
        default=dbb.DEFAULT_THRESHOLD_M,
        help=f"sampling threshold, metres (default {dbb.DEFAULT_THRESHOLD_M:g})",
    )
    build.add_argument(
        "--fps",
        type=positive_float,
        metavar="F",
        default=dbb.DEFAULT_FPS,
        help=f"resample the clips to this frame rate first (default {dbb.DEFAULT_FPS:g})",
    )
    build.add_argument(
        "--mesh",
        metavar="NAME",
        default="male1591",
        help="body model whose proportions the poses get (default male1591)",
    )
    build.add_argument(
        "--out",
        type=Path,
        metavar="DB",
        help="output file (default: the default database of the body model, "
        f"{dbb.default_database_path('<mesh>')}, which the tracker uses)",
    )
    add_data_option(build)
    build.set_defaults(func=run_build)

    info = actions.add_parser(
        "info",
        help="describe a database; optionally measure its coverage error",
        description="Print a database's size, inputs and body model, and the time to load it. "
        "With --coverage, the mean distance of each pose of the given clips to "
        "its nearest database pose.",
    )
    info.add_argument(
        "db", type=Path, nargs="?", metavar="DB", help="database file (default: the default database of male1591)"
    )
    info.add_argument(
        "--coverage",
        nargs="*",
        metavar="NAME",
        help="clips to measure the coverage error on (alone: the evaluation clips)",
    )
    add_data_option(info)
    info.set_defaults(func=run_info)


def _load_body(mesh: str, data_dir):
    from depthpose.body import load_body_model

    try:
        return load_body_model(data_dir, mesh)
    except (FileNotFoundError, ValueError) as exc:
        raise CommandError(str(exc)) from None


def run_build(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    if args.out is not None:
        check_output(args.out)
    try:
        clips = dbb.database_clips(args.data, clips=args.clips, exclude=args.exclude)
    except (FileNotFoundError, ValueError) as exc:
        raise CommandError(str(exc)) from None
    body = _load_body(args.mesh, args.data)
    out = args.out or dbb.default_database_path(body.name)
    t0 = time.perf_counter()
    with (
        tqdm(total=len(clips), desc="load clips", unit="clip", disable=None) as load_bar,
        tqdm(desc="sample poses", unit="pose", disable=None) as sample_bar,
    ):

        def loaded(name: str, n_frames: int) -> None:
            load_bar.set_postfix_str(f"{name} ({n_frames} frames)")
            load_bar.update()

        def sampled(n_selected: int, distance: float) -> None:
            sample_bar.update(n_selected - sample_bar.n)
            sample_bar.set_postfix_str(f"farthest {distance * 100:.1f} cm")

        db = dbb.build_database_from_clips(
            clips,
            body,
            data_dir=args.data,
            threshold=args.threshold,
            fps=args.fps,
            load_progress=loaded,
            sample_progress=sampled,
        )
    db.save(out)
    print(f"clips: {len(clips)} ({' '.join(clips)})")
    print(f"input frames: {db.n_input_frames} at {db.fps:g} fps")
    print(f"poses kept: {len(db)} (threshold {db.threshold:g} m)")
    print(f"body model: {db.body_model} (rest joints {db.rest_joints_hash})")
    print(f"time: {time.perf_counter() - t0:.1f} s")
    print(f"written: {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0


def run_info(args: argparse.Namespace) -> int:
    path = args.db or dbb.default_database_path()
    t0 = time.perf_counter()
    try:
        db = dbm.PoseDatabase.load(path)
    except (FileNotFoundError, dbm.DatabaseFormatError) as exc:
        raise CommandError(f"{exc} (build one with `depthpose db build`)") from None
    load_s = time.perf_counter() - t0
    print(
        f"database: {path} ({path.stat().st_size / 1e6:.1f} MB, format {dbm.FORMAT_VERSION}, "
        f"loaded in {load_s * 1e3:.0f} ms)"
    )
    print(f"poses: {len(db)} (threshold {db.threshold:g} m, from {db.n_input_frames} frames at {db.fps:g} fps)")
    print(f"body model: {db.body_model} (rest joints {db.rest_joints_hash})")
    print(f"clips: {len(db.clips)} ({' '.join(db.clips)})")
    per_clip = np.bincount(db.clip_index, minlength=len(db.clips))
    print("poses per clip: " + " ".join(f"{c}:{n}" for c, n in zip(db.clips, per_clip)))
    if args.coverage is not None:
        names = args.coverage or [c for c in dbb.EVALUATION_CLIPS if c not in db.clips]
        try:
            dbb.database_clips(args.data, clips=names, exclude=())
            errors = dbb.coverage_error(db, names, data_dir=args.data)
        except (FileNotFoundError, ValueError) as exc:
            raise CommandError(str(exc)) from None
        every = np.concatenate(list(errors.values()))
        print("coverage error (distance to the nearest database pose, cm): clip frames mean median p95")
        for name, d in errors.items():
            print(f"  {name} {len(d)} {d.mean() * 100:.2f} {np.median(d) * 100:.2f} {np.percentile(d, 95) * 100:.2f}")
        print(
            f"  all {len(every)} {every.mean() * 100:.2f} {np.median(every) * 100:.2f} "
            f"{np.percentile(every, 95) * 100:.2f}"
        )
    return 0
