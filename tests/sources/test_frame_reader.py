"""The frame reader: a blocking source never blocks the reader, recorded frames are never dropped,
live ones are (the newest wins), and a source's error is kept as one line."""

from __future__ import annotations

import threading
import time

import numpy as np

from depthpose.camera import SR4000
from depthpose.sources.base import SourceFrame
from depthpose.sources.reader import FrameReader


class _Source:
    intrinsics = SR4000
    background = None

    def __init__(self, n: int, *, live: bool, block: threading.Event | None = None, fail_after: int | None = None):
        self.n, self.live, self.block, self.fail_after = n, live, block, fail_after

    def frames(self):
        for k in range(self.n):
            if self.block is not None and k == 1:
                self.block.wait(10)  # a device that stops delivering until the test lets it go on
            if self.fail_after is not None and k == self.fail_after:
                raise RuntimeError("device unplugged\nsecond line")
            yield SourceFrame(np.full(SR4000.shape, k, np.uint16), due_s=None if self.live else k / 30)

    def close(self):
        pass


def _values(frames):
    return [int(f.depth[0, 0]) for f in frames]


def test_a_blocking_source_does_not_block_take():
    go_on = threading.Event()
    reader = FrameReader(_Source(3, live=True, block=go_on))
    assert _values([reader.take(5.0)]) == [0]
    t = time.monotonic()
    assert reader.take(0.2) is None and not reader.finished
    assert time.monotonic() - t < 1.0
    go_on.set()
    assert _values([reader.take(5.0), reader.take(5.0)]) == [1, 2]
    assert reader.take(5.0) is None and reader.finished and reader.error is None


def test_recorded_frames_wait_for_room_and_live_ones_give_way_to_newer():
    reader = FrameReader(_Source(10, live=False), capacity=2).start()
    time.sleep(0.2)  # the reader runs ahead as far as it may
    assert _values(iter(lambda: reader.take(2.0), None)) == list(range(10)) and reader.dropped == 0
    reader = FrameReader(_Source(10, live=True), capacity=2).start()
    deadline = time.monotonic() + 5
    while not reader._ended and time.monotonic() < deadline:  # the source ran to its end
        time.sleep(0.01)
    assert _values(iter(lambda: reader.take(2.0), None)) == [8, 9] and reader.dropped == 8


def test_a_failing_source_ends_with_its_error_on_one_line():
    reader = FrameReader(_Source(5, live=False, fail_after=2))
    assert _values(iter(lambda: reader.take(2.0), None)) == [0, 1]
    assert reader.finished and reader.error == "RuntimeError: device unplugged second line"
