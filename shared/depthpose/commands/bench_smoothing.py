"""``depthpose bench smoothing``: jitter and added lag of the One Euro filter on tracked poses.

Writes ``smoothing.json`` and ``smoothing.md`` into ``--out`` and prints a table. The work is
:mod:`depthpose.bench.smoothing`; the filter :mod:`depthpose.smoothing`.
"""

from __future__ import annotations

import argparse
import time

from depthpose.cli import CommandError, add_data_option, add_database_option, positive_int
from depthpose.commands.bench import add_output_option, machine_info, prepare_output_dir, print_table, write_results
from depthpose.commands.bench_accuracy import load_tracking_setup
from depthpose.smoothing import OneEuroSettings

DEFAULT_FRAMES = 150


def _non_negative_float(text: str) -> float:
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def register(benchmarks: argparse._SubParsersAction) -> None:
    d = OneEuroSettings()
    parser = benchmarks.add_parser(
        "smoothing",
        help="One Euro smoothing: jitter of a still actor and added lag on a moving one",
        description="Simulate a still actor (one frame of clip 02_05 held) and the moving clip through the "
        "sensor model, track both with the hybrid tracker, filter the joints with the One Euro filter "
        "and measure the jitter (mean frame-to-frame joint motion), the added lag (the time shift that "
        "best lays the raw track onto the filtered one, weighted by each joint's speed) and the error "
        "against the truth, raw and filtered; and the filter's lag behind ramps. Writes smoothing.json "
        "and smoothing.md into --out.",
    )
    parser.add_argument(
        "--frames", type=positive_int, default=DEFAULT_FRAMES, metavar="N", help="measured frames per actor"
    )
    parser.add_argument("--warmup", type=positive_int, default=30, metavar="N", help="frames left out first")
    parser.add_argument("--min-cutoff", type=float, default=d.min_cutoff, metavar="HZ", help="cutoff at rest")
    parser.add_argument("--beta", type=_non_negative_float, default=d.beta, help="cutoff rise per m/s of speed")
    parser.add_argument("--d-cutoff", type=float, default=d.d_cutoff, metavar="HZ", help="cutoff of the speed")
    add_database_option(parser)
    add_data_option(parser)
    add_output_option(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from depthpose.bench import smoothing

    prepare_output_dir(args.out)
    try:
        settings = OneEuroSettings(min_cutoff=args.min_cutoff, beta=args.beta, d_cutoff=args.d_cutoff)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    body, database = load_tracking_setup(args)
    t0 = time.perf_counter()
    with tqdm(total=2 * (args.frames + args.warmup), desc="bench smoothing", unit="frame", disable=None) as bar:

        def progress(frames: int) -> None:
            bar.update(frames)

        results = smoothing.run_smoothing(
            body=body,
            database=database,
            settings=settings,
            frames=args.frames,
            warmup=args.warmup,
            data_dir=getattr(args, "data", None),
            progress=progress,
        )
    machine = machine_info()
    command = (
        f"depthpose bench smoothing --frames {args.frames} --warmup {args.warmup} --min-cutoff {args.min_cutoff:g} "
        f"--beta {args.beta:g} --d-cutoff {args.d_cutoff:g} --out {args.out}"
    )
    header = f"`{command}`, {machine['date']}; {machine['cpu']} ({machine['cpu_count']} cores)."
    write_results(
        args.out,
        "smoothing",
        {
            "benchmark": "smoothing",
            "command": command,
            "seconds": round(time.perf_counter() - t0, 1),
            "machine": machine,
            "results": results,
        },
        smoothing.markdown(results, header=header),
    )
    rows = []
    for name in ("still", "moving"):
        r = results[name]
        rows.append(
            {
                "actor": name,
                "raw": r["jitter_raw_mm"],
                "smoothed": r["jitter_smoothed_mm"],
                "ratio": r["jitter_ratio"],
                "err_raw": r["error_raw_mm"],
                "err_smoothed": r["error_smoothed_mm"],
                "lag": r.get("lag_speed_weighted_ms", float("nan")),
                "lag_hands": r.get("lag_hands_ms", float("nan")),
            }
        )
    s = results["settings"]
    print(
        f"bench smoothing: One Euro min_cutoff {s['min_cutoff']:g} Hz, beta {s['beta']:g}, d_cutoff "
        f"{s['d_cutoff']:g} Hz; {args.frames} frames per actor at {results['fps']:g} fps"
    )
    print_table(
        rows,
        [
            ("actor", "actor", "s"),
            ("raw", "jitter raw mm/frame", ".2f"),
            ("smoothed", "smoothed", ".2f"),
            ("ratio", "ratio", ".1f"),
            ("err_raw", "error raw mm", ".1f"),
            ("err_smoothed", "smoothed", ".1f"),
            ("lag", "added lag ms", ".0f"),
            ("lag_hands", "hands ms", ".0f"),
        ],
    )
    print("ramp lag: " + ", ".join(f"{v} m/s {lag:.1f} ms" for v, lag in results["ramp_lag_ms"].items()))
    met = "met" if results["target"]["met"] else "not met"
    print(f"target (jitter >= 3x, lag <= {1e3 / results['fps']:.1f} ms): {met}")
    print(f"bench smoothing: wrote {args.out / 'smoothing.json'} and smoothing.md")
    return 0
