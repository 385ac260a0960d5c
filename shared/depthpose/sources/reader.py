"""A source's frames read on a thread of their own, so that a blocking camera never blocks its reader.

A camera's ``frames()`` blocks until the device has an image; one that stops delivering
would freeze the loop that waits on it (capture could neither publish its metrics nor say
that it is stalled).  :class:`FrameReader` runs the iterator on a daemon thread and hands
the frames over through a bounded queue: :meth:`FrameReader.take` waits at most its timeout.

A frame with a due time (a recording, paced by its reader) waits for room in the queue, so
none is lost; a live frame (no due time) replaces the oldest waiting when the queue is full
(the newest wins, counted in :attr:`FrameReader.dropped`), so latency cannot grow.
"""

from __future__ import annotations

import collections
import threading
import time

from depthpose.sources.base import FrameSource, SourceFrame, one_line


class FrameReader:
    """The frames of ``source``, read on a thread (started by :meth:`start` or the first :meth:`take`).

    Parameters
    ----------
    source : FrameSource
    capacity : int
        Frames waiting at most.
    """

    def __init__(self, source: FrameSource, *, capacity: int = 2) -> None:
        if capacity < 1:
            raise ValueError(f"`capacity` must be >= 1, got {capacity}")
        self.source = source
        self.capacity = capacity
        self.dropped = 0
        #: What ``frames()`` raised (one line: type and message), None while it did not.
        self.error: str | None = None
        self._frames: collections.deque[SourceFrame] = collections.deque()
        self._ended = False
        self._stopping = False
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        #: monotonic time of the last frame read from the source (None before the first).
        self.last_frame_at: float | None = None

    def start(self) -> FrameReader:
        if self._thread is None:
            self._thread = threading.Thread(target=self._read, name="depthpose-frames", daemon=True)
            self._thread.start()
        return self

    def _read(self) -> None:
        try:
            for frame in self.source.frames():
                with self._cond:
                    if frame.due_s is None and len(self._frames) >= self.capacity:
                        self._frames.popleft()
                        self.dropped += 1
                    while len(self._frames) >= self.capacity and not self._stopping:
                        self._cond.wait(0.25)
                    if self._stopping:
                        return
                    self._frames.append(frame)
                    self.last_frame_at = time.monotonic()
                    self._cond.notify_all()
        except Exception as exc:  # the driver's error: reported by take()'s caller, in one line
            with self._cond:
                self.error = one_line(f"{type(exc).__name__}: {exc}")
        finally:
            with self._cond:
                self._ended = True
                self._cond.notify_all()

    def take(self, timeout: float) -> SourceFrame | None:
        """The next frame, waiting up to ``timeout`` seconds; None when none came (see :attr:`finished`)."""
        self.start()
        with self._cond:
            if not self._cond.wait_for(lambda: self._frames or self._ended, timeout) or not self._frames:
                return None
            frame = self._frames.popleft()
            self._cond.notify_all()
            return frame

    @property
    def finished(self) -> bool:
        """Whether the source ended (or failed: :attr:`error`) and every frame was taken."""
        with self._cond:
            return self._ended and not self._frames

    def stop(self) -> None:
        """Ask the thread to stop at its next frame (a source blocked in its device stays so until
        it returns; the thread is a daemon and does not keep the process alive)."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
