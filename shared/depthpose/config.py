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

The layering is ConfigArgParse's (a maintained drop-in for argparse that adds config files and
environment variables): it turns the file's and the environment's values into the parser's own
arguments, by each option's kind (a switch, ``--x/--no-x``, a list), and lets the environment win
over the file.  Why ConfigArgParse and not pydantic-settings: the flags stay argparse's exactly
(``--connect A B``, ``--wait-for features fusion``: pydantic-settings' command line takes a list as
``--connect A --connect B`` or JSON, not as argparse's ``nargs='+'``), every value is still checked
by the same argparse types as a flag, and this module is in the client layer, which
``depthpose health`` (the base install: numpy, msgpack, zenoh and this pure-Python module, no
pydantic) uses too.  What stays here: the file's layout (the top level and ``[zenoh]`` for every
service, a table per service, an unknown table or key named with where it is), which
ConfigArgParse's TOML reader, one flat table per parser, does not have.
"""

from __future__ import annotations

import argparse
import os
import tomllib
from collections import OrderedDict
from collections.abc import Callable, Collection, Mapping
from pathlib import Path
from typing import IO, Any, NoReturn

import configargparse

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
#: argparse actions that a TOML boolean may set (``--x`` / ``--no-x``, ``--x``).
_SWITCHES = (argparse.BooleanOptionalAction, "store_true")


class ConfigError(ValueError):
    """A configuration file, variable or value that cannot be used; the message says which."""


class _Values(configargparse.ConfigFileParser):
    """The file's values for one service, already read and merged (ConfigArgParse's hook for a
    file format: an instance that returns itself when the parser makes one)."""

    def __init__(self, values: Mapping[str, object] = {}) -> None:
        super().__init__()
        self.values = values

    def __call__(self) -> _Values:
        return self

    def parse(self, stream: IO[str]) -> OrderedDict[str, Any]:
        # ConfigArgParse passes lists on and expects every other value as text.
        return OrderedDict((k, v if isinstance(v, list) else str(v)) for k, v in self.values.items())

    def get_syntax_description(self) -> str:
        return "TOML (docs/services.md, Configuration)"


class _Parser(configargparse.ArgumentParser):
    """A service's options as ConfigArgParse arguments: the variables of :data:`ENV_OPTIONS`
    attached to their options, errors raised instead of ending the process, and the options'
    names and kinds kept (for the file's checks) as they are added."""

    def __init__(self, prog: str = "depthpose", values: _Values | None = None) -> None:
        super().__init__(
            prog=prog,
            add_help=False,
            allow_abbrev=False,
            config_file_parser_class=values or _Values(),
            default_config_files=[],
            args_for_setting_config_path=[],
        )
        self.kinds: dict[str, tuple[object, object]] = {}  # option name -> (action, nargs)

    def add_argument(self, *args: Any, **kwargs: Any) -> argparse.Action:
        return self._added(super().add_argument, *args, **kwargs)

    def add_argument_group(self, *args: Any, **kwargs: Any) -> Any:
        group = super().add_argument_group(*args, **kwargs)
        add = group.add_argument
        group.add_argument = lambda *a, **k: self._added(add, *a, **k)
        return group

    def _added(self, add: Callable[..., argparse.Action], *args: Any, **kwargs: Any) -> argparse.Action:
        """``add(*args, **kwargs)``, the option's variable attached and its name and kind kept."""
        for flag in args:
            variable = next((v for v, name in ENV_OPTIONS.items() if f"--{name}" == flag), None)
            if variable is not None:
                kwargs.setdefault("env_var", variable)
        action = add(*args, **kwargs)
        for flag in action.option_strings:
            if flag.startswith("--"):
                self.kinds[flag[2:]] = (kwargs.get("action"), action.nargs)
        return action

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


def _checked(values: Mapping[str, object], kinds: Mapping[str, tuple[object, object]], source: str) -> dict:
    """``values`` by option name (``metrics_period`` is ``metrics-period``), each one an option of
    ``kinds`` and of a type it can take."""
    checked = {}
    for key, value in values.items():
        name = key.replace("_", "-")
        if name not in kinds:
            raise ConfigError(f"{source}: unknown option {key!r} (options: {', '.join(sorted(kinds))})")
        if isinstance(value, bool) and kinds[name][0] not in _SWITCHES:
            raise ConfigError(f"{source}: option {key!r} is not a switch, got {value!r}")
        if kinds[name][0] in _SWITCHES and not isinstance(value, bool):  # ConfigArgParse would take "yes", 1
            raise ConfigError(f"{source}: option {key!r} is a switch: true or false, got {value!r}")
        if not isinstance(value, (str, int, float, list)):
            raise ConfigError(f"{source}: option {key!r} must be a string, number, boolean or list, got {value!r}")
        checked[name] = value
    return checked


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
    values = _Values()
    parser = _Parser(f"depthpose {section}", values)
    add_options(parser)
    known_elsewhere: set[str] = set()
    if shared_options is not None:
        shared = _Parser()
        shared_options(shared)
        known_elsewhere = set(shared.kinds) - set(parser.kinds)
    config_file = config_file or environ.get(CONFIG_ENV)
    if config_file:
        tables = load_config_file(config_file)
        unknown = [k for k, v in tables.items() if isinstance(v, dict) and k != ZENOH_TABLE and k not in sections]
        if sections and unknown:
            raise ConfigError(
                f"{config_file}: unknown table [{unknown[0]}] (tables: {ZENOH_TABLE}, {', '.join(sections)})"
            )
        merged: dict[str, object] = {}
        top = {k: v for k, v in tables.items() if not isinstance(v, dict)}
        for where, table in (("top level", top), (f"[{ZENOH_TABLE}]", tables.get(ZENOH_TABLE, {}))):
            table = {k: v for k, v in table.items() if k.replace("_", "-") not in known_elsewhere}
            merged.update(_checked(table, parser.kinds, f"{config_file} ({where})"))
        merged.update(_checked(tables.get(section, {}), parser.kinds, f"{config_file} ([{section}])"))
        values.values = merged
    # ConfigArgParse reads a list from a variable written as [a, b]; ours are comma-separated.
    env = {}
    for variable, name in ENV_OPTIONS.items():
        if variable in environ and name in parser.kinds:
            value = environ[variable]
            env[variable] = f"[{value}]" if parser.kinds[name][1] in ("+", "*") else value
    try:
        if config_file and env:  # the file's values are checked even where the environment wins over them
            parser.parse_args([], config_file_contents="", env_vars={})
        ns = parser.parse_args([], config_file_contents="" if config_file else None, env_vars=env)
    except ConfigError as exc:
        raise ConfigError(f"{exc} (from {config_file or 'no file'} and the environment)") from None
    for dest, value in vars(explicit).items():
        if hasattr(ns, dest):
            setattr(ns, dest, value)
    return ns


def suppress_defaults(parser: argparse.ArgumentParser) -> None:
    """Make ``parser`` leave out options not given, so :func:`resolve_options` sees only flags.

    Kept by hand, on argparse's ``_actions``: argparse has no public way to leave the defaults of an
    already built parser out of its namespace (``argument_default=SUPPRESS`` is overridden by every
    option's own ``default=``, and ``set_defaults(x=SUPPRESS)`` puts the marker itself in the
    namespace), and ConfigArgParse, which layers only what one parser parses, has none either.
    """
    for action in parser._actions:
        if action.option_strings and action.dest != "help":
            action.default = argparse.SUPPRESS
