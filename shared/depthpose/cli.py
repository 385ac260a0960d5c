"""The ``depthpose`` command line: one entry point, one module per command group.

Each module in :data:`COMMAND_MODULES` (under :mod:`depthpose.commands`, or
:mod:`depthpose.services.commands` for those that start services) exposes
``register(subparsers)``, which adds its sub-command(s) and sets ``func`` on the
parser; ``func(args)`` returns the process exit code.  The commands are thin:
the work lives in the library, so services and CLI share one code path.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from depthpose import __version__

COMMAND_MODULES: tuple[str, ...] = (
    "depthpose.commands.data",
    "depthpose.commands.simulate",
    "depthpose.commands.show",
    "depthpose.commands.importer",
    "depthpose.commands.bench",
    "depthpose.commands.db",
    "depthpose.commands.track",
    "depthpose.services.commands.up",
    "depthpose.commands.osc",
    "depthpose.commands.health",
)


class CommandError(Exception):
    """A user-facing failure: printed as ``depthpose: error: ...``, exit code 1 or ``code``."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


def add_data_option(parser: argparse.ArgumentParser) -> None:
    """Accept the global ``--data DIR`` after a command too (``depthpose data check --data D``).

    SUPPRESS as default: when absent there, the value parsed before the command stands.
    """
    parser.add_argument("--data", metavar="DIR", default=argparse.SUPPRESS,
                        help="data directory (same as the global --data)")


def positive_float(text: str) -> float:
    """argparse type: a number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="depthpose",
        description="Real-time full-body pose tracking from one depth camera (Baak et al., ICCV 2011).")
    parser.add_argument("--version", action="version", version=f"depthpose {__version__}")
    parser.add_argument("--data", metavar="DIR",
                        help="data directory (default: $DEPTHPOSE_DATA, ../shared/data beside the "
                             "repository, then the user data directory)")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * min(args.verbose, 2),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except CommandError as exc:
        print(f"depthpose: error: {exc}", file=sys.stderr)
        return exc.code
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
