"""The ``depthpose`` command line: one entry point, one module per command group.

Each module in :data:`COMMANDS` exposes ``register(subparsers)``, which adds its
sub-command(s) and sets ``func`` on the parser; ``func(args)`` returns the process exit
code.  The commands are thin: the work lives in the library, so services and CLI share one
code path.  The modules live in the layer of what they need: the client commands
(``watch``, ``osc``, ``health``) in :mod:`depthpose.commands` with the wire layer, the
tracker's in :mod:`depthpose.commands`, those that start services in
:mod:`depthpose.services.commands`.  This module imports none of them by name: it imports
each when the extra it needs is installed (:data:`EXTRA_MODULES`), and otherwise registers
a stand-in that says, in one line, which extra to install.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import os
import signal
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

from depthpose import __version__


@dataclass(frozen=True)
class Command:
    """A module of commands: what it registers and the extra it needs beyond ``pip install depthpose``."""

    module: str  # the module, e.g. "depthpose.commands.track"
    names: tuple[str, ...]  # the (sub-)commands it registers
    extra: str | None = None  # None: the base install (the client) is enough
    help: str = ""  # shown for its stand-in when the extra is missing


#: The command modules, in the order of ``depthpose --help``.
COMMANDS: tuple[Command, ...] = (
    Command("depthpose.commands.data", ("data",), "tracker", "check or fetch the reference data"),
    Command("depthpose.commands.simulate", ("simulate",), "tracker", "simulate a depth recording"),
    Command("depthpose.commands.show", ("show",), "tracker", "draw a recording's frame as a PNG"),
    Command("depthpose.commands.importer", ("import",), "tracker", "import real depth data as recordings"),
    Command("depthpose.commands.bench", ("bench",), "tracker", "benchmarks"),
    Command("depthpose.commands.db", ("db",), "tracker", "build or inspect a pose database"),
    Command("depthpose.commands.track", ("track",), "tracker", "track a recording"),
    Command("depthpose.commands.record", ("record",), "tracker", "record a camera or the empty scene"),
    Command(
        "depthpose.services.commands.up",
        ("up", "service", "router"),
        "server",
        "start the system, one service or a zenoh router",
    ),
    Command("depthpose.commands.export", ("export",)),
    Command("depthpose.commands.watch", ("watch",)),
    Command("depthpose.commands.osc", ("osc",), "osc", "send the poses as OSC messages (OSCeleton style)"),
    Command("depthpose.commands.health", ("health",)),
)

#: What each extra of pyproject.toml adds, as the top-level modules it makes importable
#: (``tests/test_packaging.py`` checks them against pyproject's optional dependencies).
#: ``server`` includes ``tracker``.
EXTRA_MODULES: dict[str, tuple[str, ...]] = {
    "tracker": ("scipy", "numba", "cv2", "matplotlib", "tqdm"),
    "server": (
        "scipy",
        "numba",
        "cv2",
        "matplotlib",
        "tqdm",
        "fastapi",
        "pydantic",
        "uvicorn",
        "websockets",
        "prometheus_client",
    ),
    # The cameras' SDKs: a source that needs one names it when it is missing (depthpose.sources).
    "realsense": ("pyrealsense2",),
    "k4a": ("av",),
    # The OSC bridge (depthpose osc): python-osc.
    "osc": ("pythonosc",),
}


class CommandError(Exception):
    """A user-facing failure: printed as ``depthpose: error: ...``, exit code 1 or ``code``."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


def missing_modules(extra: str | None) -> list[str]:
    """The modules of ``extra`` (:data:`EXTRA_MODULES`) that are not installed."""
    if extra is None:
        return []
    return [name for name in EXTRA_MODULES[extra] if importlib.util.find_spec(name) is None]


def needs_extra_message(command: str, extra: str, missing: Sequence[str]) -> str:
    """The one line that names what to install for ``command``."""
    return (
        f"`depthpose {command}` needs the {extra} extra: pip install 'depthpose[{extra}]' "
        f"(missing: {', '.join(missing)})"
    )


def register_commands(subparsers: argparse._SubParsersAction, commands: Sequence[Command]) -> None:
    """Register each command module whose extra is installed; a stand-in for the others."""
    for command in commands:
        missing = missing_modules(command.extra)
        if not missing:
            try:
                importlib.import_module(command.module).register(subparsers)
                continue
            except ModuleNotFoundError as exc:  # a dependency of the extra that find_spec did not see
                if command.extra is None or (exc.name or "").split(".")[0] == "depthpose":
                    raise
                missing = [exc.name or "?"]
        for name in command.names:
            assert command.extra is not None
            _register_stand_in(subparsers, name, command.extra, missing, command.help)


def _register_stand_in(
    subparsers: argparse._SubParsersAction, name: str, extra: str, missing: Sequence[str], help_text: str
) -> None:
    message = needs_extra_message(name, extra, missing)
    parser = subparsers.add_parser(
        name, help=f"{help_text} (needs depthpose[{extra}])".lstrip(), description=message, add_help=False
    )
    parser.add_argument("args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)

    def refuse(args: argparse.Namespace) -> int:
        raise CommandError(message)

    refuse.stand_in = True  # type: ignore[attr-defined]  # main() lets its options through
    parser.set_defaults(func=refuse)


def add_data_option(parser: argparse.ArgumentParser) -> None:
    """Accept the global ``--data DIR`` after a command too (``depthpose data check --data D``).

    SUPPRESS as default: when absent there, the value parsed before the command stands.
    """
    parser.add_argument(
        "--data", metavar="DIR", default=argparse.SUPPRESS, help="data directory (same as the global --data)"
    )


def add_database_option(parser: argparse.ArgumentParser) -> None:
    """The ``--db DB`` option of the commands that track: another pose database than the default."""
    parser.add_argument("--db", type=Path, metavar="DB", help="pose database (default: the default database)")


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


def check_output(path: Path, *, flag: str = "--out", directory: bool = False) -> Path:
    """``path`` if the command can write its output there; else :class:`CommandError` (exit 2).

    Called before the work, so that a typo costs no rendering or tracking.  A file's directory
    must exist (none is created); an output directory (``directory``: the benchmarks') may be
    created, but its parent must exist.  Writing is tried (a file created and removed), so that
    a read-only file system, missing permissions or a directory where a file should be are
    found, for root too.
    """
    where = f"{flag} {path}"
    if directory and path.is_dir():
        parent = path
    elif path.is_dir():
        raise CommandError(f"{where}: is a directory; give a file name", code=2)
    elif directory and path.exists():
        raise CommandError(f"{where}: is a file, not a directory", code=2)
    else:
        parent = path.parent
    if not parent.is_dir():
        what = "exists but is not a directory" if parent.exists() else "does not exist"
        raise CommandError(f"{where}: the directory {parent} {what}; create it, or choose another {flag}", code=2)
    probe = parent / f".depthpose-write-test-{os.getpid()}"
    try:
        os.close(os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
        probe.unlink()
        if not directory and path.exists():
            with open(path, "ab"):  # appends nothing: only whether it may be written
                pass
    except OSError as exc:
        raise CommandError(
            f"{where}: cannot write there ({exc.strerror or exc}); choose another {flag}", code=2
        ) from None
    return path


class StopFlag:
    """Set by SIGINT / SIGTERM (the handler only sets a flag); call it to ask whether it was."""

    def __init__(self) -> None:
        self.set = False
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, self._handle)

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.set = True

    def __call__(self) -> bool:
        return self.set


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="depthpose",
        description="Real-time full-body pose tracking from one depth camera (Baak et al., ICCV 2011).",
    )
    parser.add_argument("--version", action="version", version=f"depthpose {__version__}")
    parser.add_argument(
        "--data",
        metavar="DIR",
        help="data directory (default: $DEPTHPOSE_DATA, ../shared/data beside the "
        "repository, then the user data directory)",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    register_commands(sub, COMMANDS)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown and not getattr(getattr(args, "func", None), "stand_in", False):
        parser.parse_args(argv)  # the usual error (exit 2); a stand-in names its extra instead
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2), format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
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
    # `python -m depthpose.cli` (how the supervisor starts every service) runs this file as
    # __main__, a second module beside depthpose.cli: its CommandError is not the one the
    # commands raise, and an error would end in a traceback. Run the canonical module's main.
    from depthpose.cli import main as _main

    sys.exit(_main())
