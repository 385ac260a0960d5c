"""``depthpose bench speed``: time per stage in the paper's Table 1 form, and its Fig. 3.

The measurement runs on one thread: unless the thread pools are already limited to one
thread (every variable of :data:`depthpose.bench.speed.ONE_CORE_ENV` is ``1``), the command
runs itself again in a child process with them set, since BLAS and numba read them once,
when imported.  Writes ``speed.json``, ``speed.md``, ``table1_stages.png`` and
``fig3_extrema.png`` into ``--out``.  The work is :mod:`depthpose.bench.speed`.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

from depthpose.cli import CommandError, add_data_option, add_database_option, positive_int
from depthpose.commands.bench import add_output_option, machine_info, prepare_output_dir, print_table, write_results
from depthpose.commands.bench_accuracy import load_tracking_setup

DEFAULT_FRAMES = 300


def register(benchmarks: argparse._SubParsersAction) -> None:
    parser = benchmarks.add_parser(
        "speed",
        help="tracker time per stage at 176x144, 88x72 and 320x240 (paper Table 1, Fig. 3), and at 1-4 m",
        description="Time the hybrid tracker per stage (median and p95 over --frames frames, one thread) at "
        "176x144 (SR4000), half resolution 88x72 (the SR4000 frames downsampled 2x2 by the "
        "preparation) and 320x240 (Kinect half), beside the paper's Table 1; and the geodesic "
        "extrema's nodes visited and time per pass: the incremental Dijkstra, a restarting one "
        "and scipy's csgraph Dijkstra per pass (the paper's Fig. 3); and the time per frame of a "
        "person 1.0, 1.5, 2.5 and 4 m from a 640x480 Kinect, with the block size bounded by the body's "
        "points and fixed at 2x2. Writes speed.json, speed.md "
        "and PNG figures into --out.",
    )
    parser.add_argument(
        "--frames",
        type=positive_int,
        default=DEFAULT_FRAMES,
        metavar="N",
        help=f"timed frames per resolution (default {DEFAULT_FRAMES}; at most 454, the "
        "length of the clip after the warm-up)",
    )
    add_database_option(parser)
    add_data_option(parser)
    add_output_option(parser)
    parser.set_defaults(func=run)


def _one_core() -> bool:
    from depthpose.bench.speed import ONE_CORE_ENV

    return all(os.environ.get(k) == v for k, v in ONE_CORE_ENV.items())


def _run_in_child(args: argparse.Namespace) -> int:
    """Run this command again with the one-thread environment; its exit code."""
    from depthpose.bench.speed import ONE_CORE_ENV

    argv = [sys.executable, "-m", "depthpose.cli"]
    if getattr(args, "data", None):
        argv += ["--data", str(args.data)]
    argv += ["bench", "speed", "--frames", str(args.frames), "--out", str(args.out)]
    if args.db is not None:
        argv += ["--db", str(args.db)]
    return subprocess.run(argv, env={**os.environ, **ONE_CORE_ENV}, check=False).returncode


def run(args: argparse.Namespace) -> int:
    from depthpose.bench import speed

    prepare_output_dir(args.out)
    if args.frames > speed.SPEED_CLIP_FRAMES - speed.WARMUP_FRAMES:
        raise CommandError(
            f"--frames must be at most {speed.SPEED_CLIP_FRAMES - speed.WARMUP_FRAMES} "
            f"(the clip {speed.SPEED_CLIP} has {speed.SPEED_CLIP_FRAMES} frames), got {args.frames}"
        )
    if not _one_core():
        print(
            "bench speed: running in a child process with " + " ".join(f"{k}=1" for k in speed.ONE_CORE_ENV), flush=True
        )
        return _run_in_child(args)
    from tqdm import tqdm

    from depthpose.bench import plots

    body, database = load_tracking_setup(args)
    t0 = time.perf_counter()
    with tqdm(total=speed.progress_total(args.frames), desc="bench speed", unit="frame", disable=None) as bar:

        def progress(frames: int, label: str) -> None:
            bar.set_postfix_str(label, refresh=False)
            bar.update(frames)

        try:
            results = speed.run_speed(
                body=body,
                database=database,
                frames=args.frames,
                data_dir=getattr(args, "data", None),
                progress=progress,
            )
        except ValueError as exc:
            raise CommandError(str(exc)) from None
    elapsed = time.perf_counter() - t0
    machine = machine_info()
    command = f"depthpose bench speed --frames {args.frames} --out {args.out}" + (f" --db {args.db}" if args.db else "")
    header = (
        f"`{command}`, {machine['date']}; {machine['cpu']} ({machine['cpu_count']} cores, load average "
        f"{machine['load_average'][0]:.1f} after the run), Python {machine['python']}, numpy "
        f"{machine['numpy']}, numba {machine['numba']}; " + ", ".join(f"{k}=1" for k in speed.ONE_CORE_ENV) + "."
    )
    write_results(
        args.out,
        "speed",
        {
            "benchmark": "speed",
            "command": command,
            "seconds": round(elapsed, 1),
            "machine": machine,
            "environment": {k: os.environ.get(k) for k in speed.ONE_CORE_ENV},
            "results": results,
        },
        speed.markdown(results, header=header),
    )
    try:
        figures = [
            plots.stage_bars(results, args.out / "table1_stages.png"),
            plots.extrema_passes(results, args.out / "fig3_extrema.png"),
        ]
    except OSError as exc:
        raise CommandError(f"cannot write the results in {args.out}: {exc.strerror or exc}") from None
    rows = []
    for r in results["resolutions"]:
        rows.append(
            {
                "res": r["label"],
                **{k: r["stages"][k]["median_ms"] for k in ("total",) + speed.STAGES},
                "p95": r["stages"]["total"]["p95_ms"],
                "cpu": r["cpu_total"]["median_ms"],
            }
        )
        if r["paper"]:
            rows.append({"res": "  paper", **r["paper"], "p95": float("nan"), "cpu": float("nan")})
    print(f"bench speed: median ms per frame over {args.frames} frames, one thread")
    print_table(
        rows,
        [
            ("res", "resolution", "s"),
            ("total", "total", ".1f"),
            ("p95", "total p95", ".1f"),
            ("cpu", "CPU", ".1f"),
            ("prep", "prep", ".2f"),
            ("local_opt", "local opt", ".2f"),
            ("extrema", "extrema", ".2f"),
            ("lookup", "lookup", ".2f"),
            ("voting", "voting", ".2f"),
        ],
    )
    print("bench speed: a 640x480 Kinect at each distance, the block size bounded by the body's points or fixed at 2x2")
    print_table(
        [
            {
                "distance": f"{row['distance_m']:g} m",
                "variant": name,
                "total": v["stages"]["total"]["median_ms"],
                "blocks": " ".join(v["blocks"]),
                "error": float("nan") if v["error_mm"] is None else v["error_mm"]["all"],
            }
            for row in results["distances"]
            for name, v in row["variants"].items()
        ],
        [
            ("distance", "distance", "s"),
            ("variant", "blocks", "s"),
            ("total", "ms/frame", ".1f"),
            ("blocks", "block sizes", "s"),
            ("error", "error (mm)", ".0f"),
        ],
    )
    print(f"{elapsed:.0f} s; wrote {args.out / 'speed.json'}, speed.md, " + ", ".join(p.name for p in figures))
    return 0
