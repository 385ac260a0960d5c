"""Service configuration from a file, the environment and flags (in rising precedence).

The file is TOML and holds the same options as the flags, named as the flags without the
leading dashes::

    camera-id = "cam0"                  # node options of every service
    [zenoh]                             # zenoh options of every service and the router
    connect = ["tcp/192.168.1.10:7447"]
    [capture]                           # the options of one service ([features], ...)
    fps = 15
    pace = "realtime"

A boolean option is ``true``/``false`` (``--x`` / ``--no-x``), a list is an array.  The
file comes from ``--config FILE`` or ``$DEPTHPOSE_CONFIG``.  The environment sets the
options of :data:`ENV_OPTIONS` (lists comma-separated).  Every value goes through the
service's own argument parser, so the file, the environment and the flags are checked
alike.
"""

from __future__ import annotations

import argparse
import os
import tomllib
from collections.abc import Callable, Collection, Mapping
from pathlib import Path
from typing import NoReturn

#: The configuration file, when ``--config`` is not given.
CONFIG_ENV = "DEPTHPOSE_CONFIG"
#: Environment variables and the option each sets.
ENV_OPTIONS: dict[str, str] = {
    "DEPTHPOSE_ZENOH_MODE": "mode",
    "DEPTHPOSE_ZENOH_CONNECT": "connect",
    "DEPTHPOSE_ZENOH_LISTEN": "listen",
    "DEPTHPOSE_CAMERA_ID": "camera-id",
}
#: The file's table of zenoh options; its top-level keys are node options.
ZENOH_TABLE = "zenoh"


class ConfigError(ValueError):
    """A configuration file, variable or value that cannot be used; the message says which."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # raise instead of exiting the process
        raise ConfigError(f"{self.prog}: {message}")


def load_config_file(path: str | os.PathLike) -> dict:
    """The tables of a TOML configuration file."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(f"cannot read the configuration file {path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"configuration file {path} is not valid TOML: {exc}") from None


def _options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    """Option name without dashes -> its action."""
    return {s[2:]: a for a in parser._actions for s in a.option_strings if s.startswith("--")}


def _argv(values: Mapping[str, object], options: dict[str, argparse.Action], source: str) -> list[str]:
    argv: list[str] = []
    for key, value in values.items():
        name = key.replace("_", "-")
        action = options.get(name)
        if action is None:
            raise ConfigError(f"{source}: unknown option {key!r} (options: {', '.join(sorted(options))})")
        if isinstance(value, bool):
            if isinstance(action, argparse.BooleanOptionalAction):
                argv.append(f"--{name}" if value else f"--no-{name}")
            elif isinstance(action, argparse._StoreTrueAction):
                argv += [f"--{name}"] if value else []
            else:
                raise ConfigError(f"{source}: option {key!r} is not a switch, got {value!r}")
        elif isinstance(value, list):
            argv += [f"--{name}", *map(str, value)]
        elif isinstance(value, (str, int, float)):
            argv += [f"--{name}", str(value)]
        else:
            raise ConfigError(f"{source}: option {key!r} must be a string, number, boolean or list, got {value!r}")
    return argv


def resolve_options(
    add_options: Callable[[argparse.ArgumentParser], None],
    explicit: argparse.Namespace,
    *,
    section: str,
    config_file: str | os.PathLike | None = None,
    environ: Mapping[str, str] | None = None,
    shared_options: Callable[[argparse.ArgumentParser], None] | None = None,
    sections: Collection[str] = (),
) -> argparse.Namespace:
    """The options of one service: defaults, then the file, the environment, the flags.

    Parameters
    ----------
    add_options : callable
        Adds the service's options (with their defaults) to a parser.
    explicit : argparse.Namespace
        The flags given on the command line, and only those (parsed with defaults
        suppressed, see :func:`suppress_defaults`).
    section : str
        The file's table of this service (``capture``, ..., ``router``).
    config_file : path, optional
        The TOML file (default ``$DEPTHPOSE_CONFIG``, or none).
    environ : mapping, optional
        The environment (default ``os.environ``).
    shared_options : callable, optional
        Adds the options every service knows: a key of the file's top level or ``[zenoh]``
        table that this service lacks but ``shared_options`` knows is skipped (the router
        has no ``camera-id``); any other unknown key is an error.
    sections : collection of str, optional
        Every table name a file may have besides ``[zenoh]``; another is an error (a typo).
    """
    environ = os.environ if environ is None else environ
    parser = _Parser(prog=f"depthpose {section}", add_help=False)
    add_options(parser)
    options = _options(parser)
    known_elsewhere: set[str] = set()
    if shared_options is not None:
        shared = _Parser(add_help=False)
        shared_options(shared)
        known_elsewhere = set(_options(shared)) - set(options)
    argv: list[str] = []
    config_file = config_file or environ.get(CONFIG_ENV)
    if config_file:
        tables = load_config_file(config_file)
        unknown = [k for k, v in tables.items() if isinstance(v, dict) and k != ZENOH_TABLE and k not in sections]
        if sections and unknown:
            raise ConfigError(
                f"{config_file}: unknown table [{unknown[0]}] (tables: {ZENOH_TABLE}, {', '.join(sections)})"
            )
        zenoh_table = tables.get(ZENOH_TABLE, {})
        top = {k: v for k, v in tables.items() if not isinstance(v, dict)}
        for values, where in ((top, "top level"), (zenoh_table, f"[{ZENOH_TABLE}]")):
            values = {k: v for k, v in values.items() if k.replace("_", "-") not in known_elsewhere}
            argv += _argv(values, options, f"{config_file} ({where})")
        argv += _argv(tables.get(section, {}), options, f"{config_file} ([{section}])")
    for variable, name in ENV_OPTIONS.items():
        if variable in environ and name in options:
            value = environ[variable]
            parts = value.split(",") if options[name].nargs in ("+", "*") else [value]
            argv += [f"--{name}", *(p.strip() for p in parts)]
    try:
        ns = parser.parse_args(argv)
    except ConfigError as exc:
        raise ConfigError(f"{exc} (from {config_file or 'no file'} and the environment)") from None
    for dest, value in vars(explicit).items():
        if hasattr(ns, dest):
            setattr(ns, dest, value)
    return ns


def suppress_defaults(parser: argparse.ArgumentParser) -> None:
    """Make ``parser`` leave out options not given, so :func:`resolve_options` sees only flags."""
    for action in parser._actions:
        if action.option_strings and action.dest != "help":
            action.default = argparse.SUPPRESS
