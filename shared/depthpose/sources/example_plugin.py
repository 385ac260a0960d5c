"""An example capture plug-in that runs: a recording file replayed as a live camera would deliver it.

A real driver has the same shape: open the device in the factory, block in ``frames()`` until
the device has the next image, stamp it, release the device in ``close()``.  Run it with::

    depthpose up --source plugin:depthpose.sources.example_plugin:make_source \\
        --plugin-option recording=REC.npz fps=30
    depthpose service capture --plugin depthpose.sources.example_plugin:make_source \\
        --plugin-option recording=REC.npz

Options (all strings, as ``--plugin-option KEY=VALUE`` passes them):

``recording``
    the ``.npz`` recording to replay (required);
``fps``
    frames per second (default: the recording's own rate);
``frames``
    stop after this many frames (default: loop for ever, as a camera does).

A driver for another camera copies this module and replaces the three marked places.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np

from depthpose.camera import Intrinsics
from depthpose.recording import Recording
from depthpose.sources.base import SourceError, SourceFrame


class ReplayCamera:
    """A "camera" whose images are those of a recording, delivered at the wall clock."""

    def __init__(self, options: dict[str, str]) -> None:
        if "recording" not in options:
            raise SourceError("the example plug-in needs --plugin-option recording=REC.npz")
        # (1) Open the device; read its intrinsics (and, if it has one, a frame of the empty scene).
        self._recording = Recording.load(options["recording"])
        self.intrinsics: Intrinsics = self._recording.intrinsics
        self.background: np.ndarray | None = self._recording.background
        rate = options.get("fps")
        steps = np.diff(self._recording.timestamps)
        self._period_s = 1.0 / float(rate) if rate else (float(np.median(steps)) if steps.size else 1 / 30)
        self._limit = int(options["frames"]) if "frames" in options else None

    def frames(self) -> Iterator[SourceFrame]:
        next_at = time.monotonic()
        k = 0
        while self._limit is None or k < self._limit:
            # (2) Block until the device has the next image: here, until its time comes.
            time.sleep(max(0.0, next_at - time.monotonic()))
            next_at += self._period_s
            depth = self._recording.depth[k % len(self._recording)]  # (H, W) uint16 mm, 0 = no reading
            # No due time (a live camera paces itself); the capture time stamped at once.
            yield SourceFrame(depth, t_capture_ns=time.time_ns(), timestamp_s=k * self._period_s)
            k += 1

    def close(self) -> None:
        # (3) Release the device.
        pass


def make_source(options: dict[str, str]) -> ReplayCamera:
    """The factory ``--plugin depthpose.sources.example_plugin:make_source`` names."""
    return ReplayCamera(options)
