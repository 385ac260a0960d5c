"""Output paths are checked before the work: one line and exit 2, no directory created.

``track``, ``simulate``, ``record``, ``show``, ``db build`` take ``--out FILE``: its directory
must exist and be writable.  The benchmarks take ``--out DIR``: DIR may be created, its parent
must exist (the default ``out/bench`` is created whole).  Each refusal comes before any
rendering or tracking: the commands here would take many seconds if they started the work.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from depthpose.camera import SR4000
from depthpose.cli import CommandError, check_output, main
from depthpose.recording import Recording

#: An error before the work comes at once (the work of these commands takes far longer).
BEFORE_WORK_S = 2.0


@pytest.fixture
def recording(tmp_path) -> Path:
    n = 400  # tracking or recording these would take minutes
    depth = np.full((n,) + SR4000.shape, 3000, dtype=np.uint16)
    return Recording(depth=depth, timestamps=np.arange(n) / 30.0, intrinsics=SR4000, meta={}).save(tmp_path / "rec.npz")


def unwritable_dir(tmp_path: Path) -> Path:
    """A directory this process cannot create files in (root ignores permission bits: /sys)."""
    if os.geteuid() == 0:
        return Path("/sys")
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o500)
    return folder


def commands(recording: Path, out: Path) -> dict[str, list[str]]:
    return {
        "track": ["track", str(recording), "--out", str(out)],
        "simulate": ["simulate", "--motion", "02_05", "--out", str(out)],
        "record": ["record", "--source", str(recording), "--out", str(out)],
        "show": ["show", str(recording), "--out", str(out)],
        "db build": ["db", "build", "--out", str(out)],
        "bench render": ["bench", "render", "--out", str(out)],
    }


def refused(argv: list[str], capsys) -> str:
    start = time.monotonic()
    code = main(argv)
    seconds = time.monotonic() - start
    err = capsys.readouterr().err
    assert code == 2, (argv, err)
    assert seconds < BEFORE_WORK_S, f"{argv}: refused after {seconds:.1f} s, after the work"
    (line,) = err.splitlines()
    assert line.startswith("depthpose: error: --out "), line
    return line


@pytest.mark.parametrize("command", list(commands(Path("r"), Path("o"))))
def test_a_missing_directory_is_refused_before_the_work_and_not_created(command, recording, tmp_path, capsys):
    out = tmp_path / "no" / "such" / ("x" if command == "bench render" else "x.json")
    line = refused(commands(recording, out)[command], capsys)
    assert "does not exist; create it, or choose another --out" in line, line
    assert not (tmp_path / "no").exists()


@pytest.mark.parametrize("command", list(commands(Path("r"), Path("o"))))
def test_an_unwritable_place_is_refused_before_the_work(command, recording, tmp_path, capsys):
    out = unwritable_dir(tmp_path) / ("depthpose-results" if command == "bench render" else "x.json")
    line = refused(commands(recording, out)[command], capsys)
    assert "cannot write there" in line or "cannot create it" in line, line


def test_a_directory_given_as_a_file_is_refused(recording, tmp_path, capsys):
    line = refused(["track", str(recording), "--out", str(tmp_path)], capsys)
    assert "is a directory; give a file name" in line


def test_a_benchmark_creates_its_directory_but_not_a_chain(tmp_path, monkeypatch):
    assert check_output(tmp_path / "new", directory=True) == tmp_path / "new"
    with pytest.raises(CommandError, match="does not exist") as error:
        check_output(tmp_path / "a" / "b", directory=True)
    assert error.value.code == 2
    bench = ["bench", "render", "--frames", "1", "--presets", "sr4000", "--stand-in"]
    assert main([*bench, "--out", str(tmp_path / "new")]) == 0
    assert (tmp_path / "new" / "render.json").is_file()
    monkeypatch.chdir(tmp_path)  # the default, out/bench, is created with its parent
    assert main(bench) == 0
    assert (tmp_path / "out" / "bench" / "render.json").is_file()
