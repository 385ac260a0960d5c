"""The RealSense source through the real SDK: a ``.db3`` written by pyrealsense2's software device
and recorder from simulated frames, read back through an ordinary ``rs.pipeline``; tracking it;
and the errors (missing SDK, wrong serial, unreadable file) as one line."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import pytest

from depthpose.cli import main
from depthpose.commands import track
from depthpose.sources.base import SourceError
from depthpose.sources.realsense import RealSenseSource, import_pyrealsense2, write_db3
from depthpose.sources.spec import open_source


@pytest.fixture(scope="module")
def db3(walk, tmp_path_factory):
    recording, _ = walk
    return write_db3(recording, tmp_path_factory.mktemp("realsense") / "walk.db3")


def test_a_db3_written_by_the_sdk_reads_back_the_same_depth_intrinsics_and_timestamps(walk, db3):
    recording, _ = walk
    source = open_source(f"realsense:{db3}")
    try:
        assert isinstance(source, RealSenseSource)
        assert source.intrinsics == recording.intrinsics  # from the stream profile, not a preset
        assert source.depth_scale == pytest.approx(0.001)
        frames = list(source.frames())
    finally:
        source.close()
    assert len(frames) == len(recording)
    for frame, expected in zip(frames, recording.depth):
        assert frame.depth.dtype == np.uint16
        np.testing.assert_array_equal(frame.depth, expected)  # to the millimetre
    np.testing.assert_allclose([f.timestamp_s for f in frames], recording.timestamps, rtol=0, atol=1e-6)
    np.testing.assert_allclose([f.due_s for f in frames], recording.timestamps - recording.timestamps[0], atol=1e-6)
    assert source.background is None  # a RealSense recording has no empty scene


def test_the_recording_loops_when_asked(walk, db3):
    recording, _ = walk
    source = RealSenseSource(path=db3, loop=True)
    try:
        frames = source.frames()
        got = [next(frames) for _ in range(len(recording) + 2)]
    finally:
        source.close()
    np.testing.assert_array_equal(got[len(recording)].depth, recording.depth[0])
    due = [f.due_s for f in got]
    assert all(b > a for a, b in zip(due, due[1:]))  # the next lap follows the last frame


def _track(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    track.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["track", *argv])
    return args.func(args)


def test_track_gives_the_same_joints_on_the_db3_as_on_the_npz(walk, db3, data_dir, tmp_path):
    _, npz = walk
    out_npz, out_db3 = tmp_path / "npz.json", tmp_path / "db3.json"
    assert _track([str(npz), "--out", str(out_npz), "--data", str(data_dir)]) == 0
    # The .db3 has no empty scene: the .npz serves as the background file (it has one).
    assert _track([f"realsense:{db3}", "--background", str(npz), "--out", str(out_db3), "--data", str(data_dir)]) == 0
    a, b = (json.loads(p.read_text()) for p in (out_npz, out_db3))
    assert len(a["frames"]) == len(b["frames"]) == 15
    joints_a = np.array([f["joints"] for f in a["frames"]], dtype=float)
    joints_b = np.array([f["joints"] for f in b["frames"]], dtype=float)
    assert np.isfinite(joints_a).all()
    np.testing.assert_allclose(joints_b, joints_a, atol=1e-6)
    assert b["intrinsics"] == a["intrinsics"]


def _one_line_error(argv: list[str], capsys) -> str:
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("depthpose: error: ") and "Traceback" not in err, err
    return err


def test_without_the_sdk_the_source_names_the_extra_in_one_line(monkeypatch, capsys, db3, tmp_path):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # `import pyrealsense2` fails
    with pytest.raises(SourceError, match=r"pip install 'depthpose\[realsense\]'"):
        import_pyrealsense2()
    err = _one_line_error(["track", f"realsense:{db3}", "--out", str(tmp_path / "r.json")], capsys)
    assert "needs the realsense extra: pip install 'depthpose[realsense]'" in err
    err = _one_line_error(["service", "capture", "--source", "realsense"], capsys)
    assert "pip install 'depthpose[realsense]'" in err


def test_a_wrong_serial_and_an_unreadable_file_fail_in_one_line(tmp_path, capsys):
    # A serial no camera has; the message says which are connected ("none" in CI).
    with pytest.raises(SourceError, match="no camera with serial 0123456789; connected: "):
        open_source("realsense:0123456789")
    garbage = tmp_path / "garbage.db3"
    garbage.write_bytes(b"not a recording" * 100)
    with pytest.raises(SourceError, match="cannot open"):
        open_source(f"realsense:{garbage}")
    err = _one_line_error(["service", "capture", "--source", f"realsense:{garbage}"], capsys)
    assert "garbage.db3" in err
    err = _one_line_error(["service", "capture", "--source", f"realsense:{tmp_path / 'missing.bag'}"], capsys)
    assert "no such file" in err
    err = _one_line_error(["record", "--source", "realsense:0123456789", "--out", str(tmp_path / "x.npz")], capsys)
    assert "no camera with serial" in err
