"""``depthpose bench accuracy``: the evaluation suite through the tracker's three modes (paper Sect. 4).

Writes ``results.json``, ``results.md`` and the figures ``fig5_sequences.png`` and
``error_over_time.png`` into ``--out``.  The work is :mod:`depthpose.bench.accuracy`, and for the
two-person sequences (their ``people`` part of the results) :mod:`depthpose.bench.people`.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from depthpose.bench import suite
from depthpose.cli import CommandError, add_data_option
from depthpose.commands.bench import add_output_option, machine_info, prepare_output_dir, print_table, write_results


def register(benchmarks: argparse._SubParsersAction) -> None:
    parser = benchmarks.add_parser(
        "accuracy",
        help="tracking accuracy on the evaluation suite, per mode (paper Sect. 4)",
        description="Simulate the evaluation suite (held-out CMU clips: walks, punches, swordplay, jumps, "
        "turns, every camera preset, heavy noise, injected losses; by default on bodies other "
        "than the tracking model's: the MakeHuman base mesh, female1605 and proxy741 at "
        "1.55-1.95 m with other proportions; see depthpose.bench.suite) and track every sequence "
        "in the modes hybrid, local and db; with the other bodies, two-person sequences (side by "
        "side, crossing, one hidden behind the other for a second) through the multi-person "
        "tracker, each person also tracked alone. Writes results.json, results.md (per sequence, per "
        "actor and overall, other bodies and the model's own body apart: mean and per-joint "
        "error, share within 10 cm, worst frame, voting split; the feature check of the "
        "geodesic extrema; recovery after a loss; per person of the two-person sequences the error "
        "together and alone, the ids, the recovery after being hidden) and PNG figures into --out.",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="the quick suite (every kind of sequence, at most 2 s each, and the two-person crossing "
        "tracked in the hybrid mode only; under a minute) instead of the full one (about 5,400 frames)",
    )
    parser.add_argument(
        "--actors",
        default="other",
        choices=suite.ACTOR_SETS,
        help="other: the suite on bodies other than the tracking model's (default); own: the "
        "own-body set, the suite as it was up to 2026-12-17 (33 sequences on the model's own "
        "body, 8 on other meshes and scales), to compare with figures measured before; "
        "all: both (twice the time)",
    )
    parser.add_argument(
        "--db",
        type=Path,
        metavar="DB",
        help="pose database (default: the default database, built on first use from the "
        "clips outside the evaluation split)",
    )
    add_data_option(parser)
    add_output_option(parser)
    parser.set_defaults(func=run)


def load_tracking_setup(args: argparse.Namespace):
    """The tracking body model and the pose database (``--db`` or the default, built with progress bars)."""
    from tqdm import tqdm

    from depthpose.body import load_body_model
    from depthpose.tracker import database as dbm
    from depthpose.tracker import database_build

    data = getattr(args, "data", None)
    try:
        body = load_body_model(data)
        if args.db is not None:
            return body, dbm.PoseDatabase.load(args.db)
        with (
            tqdm(desc="pose database: load clips", unit="clip", disable=None, leave=False) as load_bar,
            tqdm(desc="pose database: sample poses", unit="pose", disable=None, leave=False) as sample_bar,
        ):
            database = database_build.load_or_build_default_database(
                body,
                data_dir=data,
                load_progress=lambda name, n: load_bar.update(),
                sample_progress=lambda n, d: sample_bar.update(n - sample_bar.n),
            )
        return body, database
    except (FileNotFoundError, ValueError) as exc:  # DatabaseFormatError is a ValueError
        raise CommandError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from depthpose.bench import accuracy, people, plots
    from depthpose.tracker.tracker import MODES

    prepare_output_dir(args.out)
    body, database = load_tracking_setup(args)
    specs = suite.suite(quick=args.quick, actors=args.actors)
    people_specs = suite.people_suite(quick=args.quick, actors=args.actors)
    people_modes = MODES[:1] if args.quick else MODES
    name = ("quick" if args.quick else "full") + {"other": "", "own": " own-body", "all": " all-actors"}[args.actors]
    try:
        suite.check_split(specs + people_specs, database)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    t0 = time.perf_counter()
    total = accuracy.frames_to_run(specs) + people.frames_to_run(people_specs, people_modes)
    data = getattr(args, "data", None)
    with tqdm(total=total, desc="bench accuracy", unit="frame", disable=None) as bar:

        def progress(frames: int, label: str) -> None:
            bar.set_postfix_str(label, refresh=False)
            bar.update(frames)

        runs = accuracy.run_suite(specs, body=body, database=database, data_dir=data, progress=progress)
        people_runs = people.run_suite(
            people_specs, body=body, database=database, modes=people_modes, data_dir=data, progress=progress
        )
    results = accuracy.summarise(runs, suite_name=name, database=database, people=people.summarise(people_runs))
    machine = machine_info()
    command = (
        "depthpose bench accuracy"
        + (" --quick" if args.quick else "")
        + ("" if args.actors == "other" else f" --actors {args.actors}")
        + f" --out {args.out}"
        + (f" --db {args.db}" if args.db else "")
    )
    elapsed = time.perf_counter() - t0
    header = (
        f"`{command}`, {machine['date']}, {elapsed / 60:.1f} min; {machine['cpu']} "
        f"({machine['cpu_count']} cores, load average {machine['load_average'][0]:.1f}), "
        f"depthpose {machine['depthpose']}, numpy {machine['numpy']}, numba {machine['numba']}."
    )
    write_results(
        args.out,
        "results",
        {
            "benchmark": "accuracy",
            "command": command,
            "seconds": round(elapsed, 1),
            "machine": machine,
            "results": results,
        },
        accuracy.markdown(results, header=header) + people.markdown(results["people"]),
    )
    try:
        figures = [plots.sequence_bars(results, args.out / "fig5_sequences.png")]
        if results["hardest_sequence"] is not None:
            figures.append(
                plots.error_over_time(results, results["hardest_sequence"], args.out / "error_over_time.png")
            )
    except OSError as exc:
        raise CommandError(f"cannot write the results in {args.out}: {exc.strerror or exc}") from None
    _print_summary(results)
    _print_people(results["people"])
    print(f"{elapsed:.0f} s; wrote {args.out / 'results.json'}, results.md, " + ", ".join(p.name for p in figures))
    return 0


def _print_summary(results: dict) -> None:
    from depthpose.bench.accuracy import BODY_SHORT

    for kind, overall in results["overall"].items():
        if overall is None:
            continue
        rows = []
        for mode in results["modes"]:
            m = overall["modes"][mode]
            rows.append(
                {
                    "mode": mode,
                    "mean": m["mean_mm"] or float("nan"),
                    "within": 100 * (m["within_share"] or 0.0),
                    "local": 100 * m["voting"].get("local", 0.0),
                    "database": 100 * m["voting"].get("database", 0.0),
                }
            )
        fc = overall["feature_check"]
        print(
            f"{results['suite']} suite, {BODY_SHORT[kind]}: {len(overall['sequences'])} sequences without a loss, "
            f"{overall['frames']} frames (feature check: all five extrema on the end effectors in "
            f"{100 * (fc['all_five_share'] or 0):.0f}% of {fc['frames']} frames)"
        )
        print_table(
            rows,
            [
                ("mode", "mode", "s"),
                ("mean", "mean error (mm)", ".1f"),
                ("within", "within 10 cm (%)", ".1f"),
                ("local", "won by local (%)", ".0f"),
                ("database", "won by database (%)", ".0f"),
            ],
        )


def _print_people(sequences: list[dict]) -> None:
    """Per person of the two-person sequences: the first mode's error together and alone, ids, recovery."""
    rows = []
    for s in sequences:
        for p in s["people"]:
            mode, m = next(iter(p["modes"].items()))
            rows.append(
                {
                    "sequence": s["name"],
                    "person": p["actor"],
                    "mode": mode,
                    "together": m["together"]["mean_mm"] or float("nan"),
                    "alone": m["alone"]["mean_mm"] or float("nan"),
                    "ids": len(m["ids"]),
                    "back": "-" if m["frames_to_within_after_hidden"] is None else m["frames_to_within_after_hidden"],
                }
            )
    if rows:
        print_table(
            rows,
            [
                ("sequence", "two people", "s"),
                ("person", "person", "s"),
                ("mode", "mode", "s"),
                ("together", "together (mm)", ".1f"),
                ("alone", "alone (mm)", ".1f"),
                ("ids", "ids", "d"),
                ("back", "frames to <10 cm after hidden", ""),
            ],
        )
