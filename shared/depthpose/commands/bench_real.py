"""``depthpose bench real``: the tracker on real Kinect v1 depth (UTD-MHAD, Skeltrack).

Writes ``results.json``, ``results.md``, ``real_bars.png`` and ``skeltrack.png`` into
``--out``.  The work is :mod:`depthpose.bench.real`.
"""

from __future__ import annotations

import argparse
import time

from depthpose.cli import CommandError, add_data_option, add_database_option
from depthpose.commands.bench import add_output_option, machine_info, prepare_output_dir, print_table, write_results
from depthpose.commands.bench_accuracy import load_tracking_setup
from depthpose.tracker.tracker import MODES


def register(benchmarks: argparse._SubParsersAction) -> None:
    parser = benchmarks.add_parser(
        "real",
        help="tracking on real Kinect v1 depth against the Kinect SDK's skeleton (UTD-MHAD)",
        description="Track every UTD-MHAD sequence of the data directory (real Kinect v1 depth, 320x240) in "
        "the modes hybrid, local and db and compare with the Kinect SDK's skeleton that came with "
        "it (a peer tracker's output, not ground truth): per action, per joint and overall the mean "
        "distance, raw and with a per-joint constant offset removed (estimated in the torso's frame "
        "on the other subject's sequences), the share within 10 cm, frames per second; and the 12 "
        "Skeltrack frames (joints on the person, extrema near head and hands, a figure of each "
        "fit). Writes results.json, results.md, real_bars.png and skeltrack.png into --out.",
    )
    parser.add_argument(
        "--quick", action="store_true", help="six actions of both subjects, trial 1 (12 sequences, about 3 minutes)"
    )
    parser.add_argument("--modes", default=",".join(MODES), help="comma-separated modes (default: all three)")
    parser.add_argument(
        "--measure-offsets",
        action="store_true",
        help="also print the Kinect SDK joints' definitional offsets measured on subject 1 "
        "(hybrid mode; the table of depthpose.body.kinect)",
    )
    add_database_option(parser)
    add_data_option(parser)
    add_output_option(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    prepare_output_dir(args.out)
    from depthpose.bench import plots, real
    from depthpose.datasets import utd_mhad
    from depthpose.datasets.skeltrack import read_skeltrack
    from depthpose.paths import resolve_data_dir
    from depthpose.recording import RecordingError

    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    unknown = [m for m in modes if m not in MODES]
    if unknown or not modes:
        raise CommandError(f"--modes must name some of {', '.join(MODES)}, got {args.modes!r}")
    data = resolve_data_dir(getattr(args, "data", None))
    try:
        sequences = real.select_sequences(data, quick=args.quick)
    except FileNotFoundError as exc:
        raise CommandError(str(exc)) from None
    body, database = load_tracking_setup(args)
    t0 = time.perf_counter()
    try:
        total = sum(utd_mhad.frame_count(s) for s in sequences) * len(modes)
        with tqdm(total=total, desc="bench real", unit="frame", disable=None) as bar:

            def advance(frames: int, label: str) -> None:
                bar.update(frames)

            runs = real.run_utd(sequences, body=body, database=database, modes=modes, progress=advance)
    except RecordingError as exc:
        raise CommandError(str(exc)) from None
    results = real.summarise(runs)
    if args.measure_offsets:
        hybrid = [r for r in runs if r.mode == "hybrid" and r.sequence.subject == 1]
        if not hybrid:
            raise CommandError("--measure-offsets needs the hybrid mode and subject 1's sequences")
        offsets = real.definition_offsets(hybrid)
        print("definitional offsets (mm, in each joint's bone frame: left, up, forward), subject 1, hybrid:")
        for name, value in zip(real.JOINT_NAMES, offsets):
            print(f'    "{name}": ({1000 * value[0]:.0f}, {1000 * value[1]:.0f}, {1000 * value[2]:.0f}),')
    skeltrack = None
    skeltrack_dir = data / "skeltrack-kinect"
    if skeltrack_dir.is_dir():
        recording = read_skeltrack(skeltrack_dir)
        skeltrack = real.run_skeltrack(recording, body=body, database=database, params=real.skeltrack_params(recording))
    elapsed = time.perf_counter() - t0
    machine = machine_info()
    skeltrack_summary = None if skeltrack is None else {k: v for k, v in skeltrack.items() if k != "estimates"}
    document = {
        "benchmark": "real",
        "variant": "quick" if args.quick else "full",
        "machine": machine,
        "seconds": round(elapsed, 1),
        "utd_mhad": results,
        "skeltrack": skeltrack_summary,
    }
    header = (
        f"# depthpose bench real{' --quick' if args.quick else ''}\n\n"
        f"{time.strftime('%Y-%m-%d')}, {machine['cpu']}, {elapsed:.0f} s\n"
    )
    write_results(args.out, "results", document, real.markdown(results, skeltrack_summary, header=header))
    plots.real_bars(results, args.out / "real_bars.png")
    written = ["results.json", "results.md", "real_bars.png"]
    if skeltrack is not None:
        real.skeltrack_sheet(recording, skeltrack, args.out / "skeltrack.png")
        written.append("skeltrack.png")
    rows = [{"mode": m, **results["by_mode"][m]["overall"]} for m in modes]
    print_table(
        rows,
        [
            ("mode", "mode", "s"),
            ("raw_mm", "raw (mm)", ".1f"),
            ("corrected_mm", "corrected (mm)", ".1f"),
            ("corrected_own_mm", "corrected, own subject (mm)", ".1f"),
            ("hands_raw_mm", "hands+wrists raw (mm)", ".1f"),
            ("within_share", "within 10 cm", ".1%"),
            ("median_ms_per_frame", "ms/frame", ".2f"),
        ],
    )
    if skeltrack is not None:
        print(
            f"Skeltrack: {skeltrack['frames_all_on_person']} of {skeltrack['n_frames']} frames with "
            f"{', '.join(skeltrack['joints_checked'])} on the person"
        )
    print(f"{elapsed:.0f} s; wrote {args.out}/{', '.join(written)}")
    return 0
