"""Capture's sources: recordings at their pace or at a set rate, looping, the simulator, plug-ins."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from depthpose.camera import SR4000
from depthpose.messages import background_content_id
from depthpose.recording import Recording
from depthpose.sources.base import FrameSource, SourceError
from depthpose.sources.plugin import plugin_source
from depthpose.sources.recording import RecordingSource, simulated_source


def _recording(n: int = 3) -> Recording:
    depth = np.arange(n, dtype=np.uint16)[:, None, None] * np.ones((1,) + SR4000.shape, np.uint16)
    return Recording(
        depth=depth,
        timestamps=10.0 + np.array([0.0, 0.1, 0.3])[:n],
        intrinsics=SR4000,
        background=np.full(SR4000.shape, 4000, np.uint16),
    )


def test_a_recording_plays_at_its_timestamps_or_a_set_rate_and_loops():
    frames = list(itertools.islice(RecordingSource(_recording()).frames(), 7))
    # Due times from the timestamps; the next lap follows one median interval (0.15 s) later.
    np.testing.assert_allclose([f.due_s for f in frames], [0.0, 0.1, 0.3, 0.45, 0.55, 0.75, 0.9])
    assert [int(f.depth[0, 0]) for f in frames] == [0, 1, 2, 0, 1, 2, 0]
    once = list(RecordingSource(_recording(), fps=20.0, loop=False).frames())
    np.testing.assert_allclose([f.due_s for f in once], [0.0, 0.05, 0.1])
    assert isinstance(RecordingSource(_recording()), FrameSource)
    with pytest.raises(ValueError, match="`fps`"):
        RecordingSource(_recording(), fps=0)


def test_background_ids_follow_the_content():
    a, b = _recording().background, _recording().background.copy()
    assert background_content_id(a) == background_content_id(b) != 0
    b[0, 0] += 1
    assert background_content_id(a) != background_content_id(b)


def test_the_simulator_renders_a_clip_once_and_streams_it(data_dir):
    source = simulated_source("02_05", seconds=0.2, fps=30.0, loop=False, data_dir=data_dir)
    frames = list(source.frames())
    assert len(frames) == 6 and source.intrinsics == SR4000 and source.background.dtype == np.uint16
    np.testing.assert_allclose([f.due_s for f in frames], np.arange(6) / 30.0)
    assert all((f.depth > 0).any() and f.depth.shape == SR4000.shape for f in frames)


PLUGIN = """
from depthpose.camera import SR4000
from depthpose.sources.base import SourceFrame
import numpy as np

class Camera:
    intrinsics = SR4000
    background = None
    def __init__(self, options):
        self.n = int(options["frames"])
    def frames(self):
        for k in range(self.n):
            yield SourceFrame(np.full(SR4000.shape, k, np.uint16), t_capture_ns=1000 + k)
    def close(self):
        pass

def make(options):
    return Camera(options)

def broken(options):
    return object()
"""


def test_a_plugin_factory_makes_the_source(tmp_path, monkeypatch):
    (tmp_path / "fake_depth_camera.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    source = plugin_source("fake_depth_camera:make", {"frames": "2"})
    assert [f.t_capture_ns for f in source.frames()] == [1000, 1001]
    for spec, words in [
        ("fake_depth_camera", "MODULE:FACTORY"),
        ("no_such_module_x:make", "cannot load"),
        ("fake_depth_camera:missing", "cannot load"),
        ("fake_depth_camera:broken", "lacks"),
    ]:
        with pytest.raises(SourceError, match=words):
            plugin_source(spec, {})


def test_a_plugin_written_for_the_first_release_still_runs(tmp_path, monkeypatch):
    # The first release's documented example imported SourceFrame from capture's own module.
    old = PLUGIN.replace(
        "from depthpose.sources.base import SourceFrame", "from depthpose.services.capture.sources import SourceFrame"
    )
    assert old != PLUGIN
    (tmp_path / "old_depth_camera.py").write_text(old)
    monkeypatch.syspath_prepend(str(tmp_path))
    source = plugin_source("old_depth_camera:make", {"frames": "3"})
    assert isinstance(source, FrameSource)
    assert [f.t_capture_ns for f in source.frames()] == [1000, 1001, 1002]
