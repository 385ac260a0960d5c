"""``depthpose data check|fetch``: is the reference data there, and get it if not."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from depthpose import data
from depthpose.cli import CommandError, add_data_option, positive_float, positive_int
from depthpose.paths import choose_data_dir, data_dir_candidates, user_data_dir

_WHY = {
    "--data": "given with --data",
    "DEPTHPOSE_DATA": "given by $DEPTHPOSE_DATA",
    "beside the repository": "../shared/data beside the repository checkout",
    "user data directory": "the user data directory",
}
_NAMED_IN_ERROR = 10  # a check error names at most this many damaged files, else counts them


def register(subparsers: argparse._SubParsersAction) -> None:
    required = _titles(g for g in data.manifest() if g.required)
    optional = _titles(g for g in data.manifest() if not g.required)
    parser = subparsers.add_parser(
        "data",
        help="check or fetch the reference data (body model, mocap, real depth)",
        description=f"The reference data: {required} (required) and {optional} (optional). "
        "`check` tells what the data directory holds, `fetch` downloads what is "
        "missing from the public origins.",
    )
    actions = parser.add_subparsers(dest="data_action", metavar="ACTION", required=True)

    check = actions.add_parser(
        "check",
        help="list the data found and missing, verify checksums",
        description="List, per group, the files found and missing in the data directory and "
        "verify their SHA-256 digests (the whole set hashes in about a second). "
        f"Exits 1 when a required group ({required}) is incomplete.",
    )
    add_data_option(check)
    check.set_defaults(func=run_check)

    fetch = actions.add_parser(
        "fetch",
        help="download the data from its public origins",
        description="Download the data files from their public origins, verify each SHA-256 "
        "digest and move it into place; files already present and valid are kept.",
    )
    fetch.add_argument(
        "--only",
        metavar="GROUP",
        action="append",
        choices=data.group_names(),
        help=f"fetch only this group (repeatable): {', '.join(data.group_names())}",
    )
    fetch.add_argument("--mirror", metavar="URL", help="fetch URL/<relative path> instead of the public origins")
    fetch.add_argument(
        "--dest",
        metavar="DIR",
        type=Path,
        help="directory to fill (default: --data or $DEPTHPOSE_DATA if given, "
        f"else the user data directory, now {user_data_dir()})",
    )
    defaults = data.FetchOptions()
    fetch.add_argument(
        "--timeout",
        metavar="SECONDS",
        type=positive_float,
        default=defaults.timeout_s,
        help=f"network timeout per request (default {defaults.timeout_s:g})",
    )
    fetch.add_argument(
        "--attempts",
        metavar="N",
        type=positive_int,
        default=defaults.attempts,
        help=f"tries per URL on transient errors such as timeouts and HTTP 5xx (default {defaults.attempts})",
    )
    fetch.add_argument(
        "--no-progress",
        dest="progress",
        action="store_false",
        default=None,
        help="no progress bar (it is shown only on a terminal anyway)",
    )
    add_data_option(fetch)
    fetch.set_defaults(func=run_fetch)


def run_check(args: argparse.Namespace) -> int:
    source, root = choose_data_dir(args.data)
    print(f"data directory: {root}")
    print(f"  chosen because: {_WHY.get(source, source)}" + ("" if root.is_dir() else " (it does not exist)"))
    for label, path in data_dir_candidates(args.data):
        if path != root:
            print(f"  also tried: {path} ({label}, {'exists' if path.is_dir() else 'absent'})")
    report = data.check_data_dir(root)
    for status in report.groups:
        group = status.group
        n_ok = len(status.files) - len(status.problems)
        kind = "required" if group.required else "optional"
        print(f"{group.title} [{group.name}, {kind}]: {n_ok}/{len(status.files)} files ok - {group.what}")
        if n_ok == 0 and all(p.state is data.FileState.MISSING for p in status.problems):
            folder = os.path.commonpath([f.path for f in group.files])
            print(f"    missing: all {len(group.files)} files under {folder}/")
            continue
        for problem in status.problems:
            detail = f" ({problem.detail})" if problem.detail else ""
            print(f"    {problem.state.value}: {problem.file.path}{detail}")
    if not report.usable:
        bad = report.missing_required()
        groups = [s.group for s in report.groups if s.group.required and not s.complete]
        named = ", ".join(p.file.path for p in bad) if len(bad) <= _NAMED_IN_ERROR else f"{len(bad)} files (see above)"
        raise CommandError(
            f"the {_titles(groups)} data in {root} is incomplete; missing or damaged: {named}. "
            "Run `depthpose data fetch` to download it, or point --data / $DEPTHPOSE_DATA at "
            "a directory that holds it."
        )
    optional_gaps = [s.group.name for s in report.groups if not s.group.required and not s.complete]
    if optional_gaps:
        only = " ".join(f"--only {name}" for name in optional_gaps)
        print(
            f"optional data incomplete ({', '.join(optional_gaps)}): what uses it will be "
            f"skipped; `depthpose data fetch {only}` gets it"
        )
    print("data ok")
    return 0


def _titles(groups) -> str:
    """The titles of (at least one) groups as prose: "a", "a and b", "a, b and c"."""
    titles = [g.title for g in groups]
    return titles[0] if len(titles) == 1 else f"{', '.join(titles[:-1])} and {titles[-1]}"


def run_fetch(args: argparse.Namespace) -> int:
    if args.dest is not None:
        dest = args.dest
    elif args.data or os.environ.get("DEPTHPOSE_DATA"):
        dest = choose_data_dir(args.data)[1]
    else:
        dest = user_data_dir()
    origin = args.mirror or "the public origins"
    print(f"fetching {', '.join(args.only) if args.only else 'all data'} from {origin} into {dest}")
    options = data.FetchOptions(timeout_s=args.timeout, attempts=args.attempts)
    try:
        report = data.fetch(dest, groups=args.only, mirror=args.mirror, options=options, progress=args.progress)
    except OSError as exc:
        raise CommandError(f"cannot write to {dest}: {exc}") from None
    size_mb = sum(f.size for f in report.downloaded) / 1e6
    print(
        f"downloaded {len(report.downloaded)} files ({size_mb:.1f} MB), {len(report.skipped)} already present and valid"
    )
    if report.failed:
        raise CommandError(
            f"{len(report.failed)} file(s) could not be fetched:\n" + "\n".join(message for _, message in report.failed)
        )
    used = choose_data_dir(args.data)[1]
    if used.resolve() != dest.resolve():
        print(
            f"note: depthpose reads its data from {used}; pass --data {dest} "
            f"(or set DEPTHPOSE_DATA) to use what was fetched"
        )
    return 0
