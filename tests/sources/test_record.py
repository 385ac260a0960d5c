"""``depthpose record``: a recording of a file source is the source's frames; ``--background``
writes the per-pixel median of the valid readings; ``up``, ``service capture``, ``track`` and
``record`` take a background file with ``--background``; the documented plug-in example runs."""

from __future__ import annotations

import argparse
import time

import numpy as np
import pytest

from depthpose.camera import SR4000, Intrinsics
from depthpose.cli import main
from depthpose.commands.track import read_source
from depthpose.recording import Recording
from depthpose.sources.base import SourceError
from depthpose.sources.collect import load_background, median_background
from depthpose.sources.plugin import plugin_source
from depthpose.sources.realsense import write_db3

EXAMPLE = "plugin:depthpose.sources.example_plugin:make_source"


def test_a_recording_of_a_file_source_is_its_frames(walk, tmp_path, capsys):
    recording, npz = walk
    out = tmp_path / "copy.npz"
    assert main(["record", "--source", str(npz), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "record: 15 frames" in captured.err and f"wrote 15 frames (176x144) to {out}" in captured.out
    copy = Recording.load(out)
    np.testing.assert_array_equal(copy.depth, recording.depth)
    np.testing.assert_array_equal(copy.timestamps, recording.timestamps)
    np.testing.assert_array_equal(copy.background, recording.background)
    assert copy.intrinsics == recording.intrinsics and copy.meta["source"] == f"recording:{npz}"

    # --seconds: the frames of the first S seconds; a RealSense recording through the SDK the same.
    db3 = write_db3(recording, tmp_path / "walk.db3")
    out = tmp_path / "part.npz"
    assert main(["record", "--source", f"realsense:{db3}", "--seconds", "0.25", "--out", str(out)]) == 0
    assert "record: 8 frames, 0.2 of 0.25 s" in capsys.readouterr().err
    part = Recording.load(out)
    np.testing.assert_array_equal(part.depth, recording.depth[:8])
    np.testing.assert_allclose(part.timestamps, recording.timestamps[:8], atol=1e-6)
    assert part.background is None and part.meta["depth_scale_m"] == pytest.approx(0.001)


def _scene(tmp_path):
    """Five frames of a 176x144 scene whose per-pixel median is known, with missing readings."""
    rng = np.random.default_rng(1)
    frames = rng.integers(1000, 4000, size=(5,) + SR4000.shape).astype(np.uint16)
    frames[:, 0, 0] = [0, 0, 0, 0, 0]  # never read: 0
    frames[:, 0, 1] = [0, 1200, 0, 1000, 0]  # two readings: their mean, 1100
    frames[:, 0, 2] = [3000, 0, 10, 2000, 2500]  # four readings: (2000 + 2500) / 2 = 2250
    frames[:, 0, 3] = [5, 7, 0, 6, 65000]  # four readings: 6.5 -> 6 (round half to even)
    path = Recording(depth=frames, timestamps=np.arange(5) / 30, intrinsics=SR4000).save(tmp_path / "empty.npz")
    return frames, path


def test_background_writes_the_median_of_the_valid_readings(tmp_path, capsys):
    frames, scene = _scene(tmp_path)
    out = tmp_path / "bg.npz"
    assert main(["record", "--source", str(scene), "--background", "--frames", "5", "--out", str(out)]) == 0
    assert "wrote the empty scene (5 frames" in capsys.readouterr().out
    written = Recording.load(out)
    assert written.meta["kind"] == "background" and written.meta["frames"] == 5 and len(written) == 1
    np.testing.assert_array_equal(written.depth[0], written.background)
    assert list(written.background[0, :4]) == [0, 1100, 2250, 6]
    # Elsewhere every frame has a reading: numpy's median of the five.
    np.testing.assert_array_equal(written.background[1:], np.median(frames[:, 1:], axis=0).astype(np.uint16))
    np.testing.assert_array_equal(median_background(frames), written.background)
    # --frames 3: the first three only.
    assert main(["record", "--source", str(scene), "--background", "--frames", "3", "--out", str(out)]) == 0
    np.testing.assert_array_equal(Recording.load(out).background[1:], np.median(frames[:3, 1:], axis=0))
    assert main(["record", "--source", str(scene), "--background", "--seconds", "1", "--out", str(out)]) == 1
    assert "not --seconds" in capsys.readouterr().err


def test_up_capture_track_and_record_take_a_background_file(walk, tmp_path):
    from depthpose.services.capture.service import CaptureSettings
    from depthpose.services.commands.up import capture_arguments

    recording, npz = walk
    frames, scene = _scene(tmp_path)
    bg = tmp_path / "bg.npz"
    assert main(["record", "--source", str(scene), "--background", "--out", str(bg)]) == 0
    empty = load_background(bg)

    # track: the background file's empty scene replaces the recording's.
    tracked = read_source(str(npz), seconds=None, background=bg, data_dir=None)
    np.testing.assert_array_equal(tracked.background, empty)
    np.testing.assert_array_equal(tracked.depth, recording.depth)
    # record: stored with the frames.
    out = tmp_path / "with-bg.npz"
    assert main(["record", "--source", str(npz), "--seconds", "0.1", "--background", str(bg), "--out", str(out)]) == 0
    np.testing.assert_array_equal(Recording.load(out).background, empty)
    # service capture: the source's background is the file's.
    source = CaptureSettings(source=str(npz), background=bg).make_source()
    np.testing.assert_array_equal(source.background, empty)
    # up hands it to capture.
    args = argparse.Namespace(
        source=str(npz), recording=None, background=bg, plugin_option=[], fps=None, motion="02_05", camera="sr4000"
    )
    capture_args, _, _ = capture_arguments(args)
    assert capture_args == ["--source", str(npz), "--background", str(bg)]

    # A background of another size, or a file without one: one clear error.
    other = Recording(
        depth=np.ones((1, 10, 12), np.uint16), timestamps=[0.0], intrinsics=Intrinsics(9, 9, 6, 5, 12, 10)
    )
    small = other.save(tmp_path / "small.npz")
    with pytest.raises(SourceError, match="has no background"):
        CaptureSettings(source=str(npz), background=small).make_source()
    small_bg = Recording(**{**other.__dict__, "background": other.depth[0]}).save(tmp_path / "small-bg.npz")
    with pytest.raises(SourceError, match="12x10, the camera's images are 176x144"):
        CaptureSettings(source=str(npz), background=small_bg).make_source()


def test_the_documented_plugin_example_runs(walk, tmp_path):
    recording, npz = walk
    source = plugin_source(EXAMPLE.removeprefix("plugin:"), {"recording": str(npz), "fps": "50", "frames": "5"})
    started = time.monotonic()
    frames = list(source.frames())
    assert time.monotonic() - started >= 4 / 50 * 0.9  # delivered at the camera's rate, blocking
    assert [f.due_s for f in frames] == [None] * 5  # a live camera: published at once
    stamps = [f.t_capture_ns for f in frames]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    for frame, expected in zip(frames, recording.depth):
        np.testing.assert_array_equal(frame.depth, expected)
    # As its docstring runs it, through a command.
    out = tmp_path / "plugin.npz"
    argv = ["record", "--source", EXAMPLE, "--plugin-option", f"recording={npz}", "fps=60", "frames=6"]
    assert main([*argv, "--out", str(out)]) == 0
    np.testing.assert_array_equal(Recording.load(out).depth, recording.depth[:6])
    with pytest.raises(SourceError, match="needs --plugin-option recording=REC.npz"):
        plugin_source(EXAMPLE.removeprefix("plugin:"), {})


def test_the_background_names_the_floor_and_the_cameras_tilt(data_dir, tmp_path, capsys):
    import re

    from depthpose.camera import camera_preset
    from depthpose.sim.scene import Scene
    from depthpose.sim.sensor import sensor_preset

    intrinsics = camera_preset("kinect-half")
    shelf = Scene(floor_y=-1.6, pitch_deg=20).background_depth(intrinsics)
    frames = np.stack([sensor_preset("kinect-half").apply(shelf, np.random.default_rng(k)) for k in range(3)])
    empty = tmp_path / "empty.npz"
    Recording(depth=frames, timestamps=np.arange(3) / 30.0, intrinsics=intrinsics).save(empty)
    assert main(["record", "--source", str(empty), "--background", "--out", str(tmp_path / "bg.npz")]) == 0
    (line,) = [row for row in capsys.readouterr().out.splitlines() if row.startswith("the floor:")]
    height, pitch = (
        float(x) for x in re.search(r"camera ([0-9.]+) m above it, looking down ([0-9.-]+)", line).groups()
    )
    assert abs(height - 1.6) < 0.05 and abs(pitch - 20) < 2.0, line
