"""The `depthpose` command line: help, errors a person can act on, the installed entry point."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from depthpose import cli
from depthpose.camera import CAMERA_PRESETS
from depthpose.cli import COMMANDS, build_parser, main


def _sub_actions(parser: argparse.ArgumentParser) -> list[argparse._SubParsersAction]:
    return [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]


def _commands(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()):
    """Every (argv prefix, parser) of the command tree, leaves and inner nodes."""
    for action in _sub_actions(parser):
        for name, sub in action.choices.items():
            yield prefix + (name,), sub
            yield from _commands(sub, prefix + (name,))


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    top = [name for action in _sub_actions(build_parser()) for name in action.choices]
    assert top == [name for command in COMMANDS for name in command.names]
    listed = {line.split()[0] for line in out.splitlines() if line.startswith("    ")}
    assert set(top) <= listed, f"missing from --help: {set(top) - listed}"


def test_a_command_whose_extra_is_missing_names_the_extra_in_one_line(capsys, monkeypatch):
    monkeypatch.setitem(cli.EXTRA_MODULES, "tracker", ("depthpose_no_such_module",))
    monkeypatch.setitem(cli.EXTRA_MODULES, "server", ("depthpose_no_such_module",))
    assert main(["track", "rec.npz", "--mode", "local"]) == 1
    assert main(["service", "capture"]) == 1
    assert main(["bench", "pipeline"]) == 1
    err = capsys.readouterr().err.splitlines()
    assert err == [
        "depthpose: error: `depthpose track` needs the tracker extra: pip install 'depthpose[tracker]' "
        "(missing: depthpose_no_such_module)",
        "depthpose: error: `depthpose service` needs the server extra: pip install 'depthpose[server]' "
        "(missing: depthpose_no_such_module)",
        "depthpose: error: `depthpose bench` needs the tracker extra: pip install 'depthpose[tracker]' "
        "(missing: depthpose_no_such_module)",
    ]
    assert "needs depthpose[tracker]" in build_parser().format_help()


def test_no_command_prints_help_and_exits_2(capsys):
    assert main([]) == 2
    assert "usage: depthpose" in capsys.readouterr().out


def test_unknown_command_is_named(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["nosuchcommand"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'nosuchcommand'" in err and "'data'" in err


def test_data_needs_an_action(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["data"])
    assert exit_info.value.code == 2
    assert "ACTION" in capsys.readouterr().err


def test_data_check_on_a_missing_directory_exits_1(capsys):
    assert main(["data", "check", "--data", "/nonexistent/depthpose-data"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("depthpose: error: ") and "/nonexistent/depthpose-data" in err


def test_fetch_rejects_an_unknown_group(capsys):
    with pytest.raises(SystemExit):
        main(["data", "fetch", "--only", "faces"])
    assert "invalid choice: 'faces'" in capsys.readouterr().err


def test_bad_camera_name_is_a_clear_error():
    """Every command that takes --camera names the bad value and the valid presets."""
    with_camera = [
        argv
        for argv, parser in _commands(build_parser())
        if any("--camera" in a.option_strings for a in parser._actions)
    ]
    if not with_camera:
        pytest.skip("no command takes --camera yet")
    for argv in with_camera:
        run = subprocess.run(
            [sys.executable, "-m", "depthpose.cli", *argv, "--camera", "nosuchcam"],
            capture_output=True,
            text=True,
            timeout=120,
            stdin=subprocess.DEVNULL,
        )
        assert run.returncode != 0, argv
        assert "nosuchcam" in run.stderr, (argv, run.stderr)
        assert all(name in run.stderr for name in CAMERA_PRESETS), (argv, run.stderr)


def test_a_command_error_is_one_line_under_python_m_too(tmp_path):
    """``python -m depthpose.cli`` (how the supervisor starts the services) turns a CommandError
    into one line, as the installed script does: no traceback."""
    run = subprocess.run(
        [sys.executable, "-m", "depthpose.cli", "track", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )
    assert run.returncode == 1
    assert run.stderr == f"depthpose: error: {tmp_path / 'missing.npz'}: no such file\n"


def test_installed_entry_point_runs():
    script = Path(sys.executable).with_name("depthpose")
    assert script.exists(), "the console script is missing: pip install -e '.[test,lint]'"
    run = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert run.returncode == 0, run.stderr
    assert "data" in run.stdout and "usage: depthpose" in run.stdout
