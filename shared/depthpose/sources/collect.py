"""A source's frames as a recording, and the empty scene (the background) as the median of frames.

Background files (``depthpose record --background --out BG.npz``; ``--background BG.npz`` of
``up``, ``service capture``, ``track`` and ``record``) are recordings (``docs/recording-format.md``)
of one frame: its ``depth`` and its ``background`` are both the empty scene, and ``meta`` says
``"kind": "background"`` and how many frames the median took.  Any recording that has a
``background`` serves as a background file (a simulated one, say).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from depthpose.camera import Intrinsics
from depthpose.recording import Recording, RecordingError
from depthpose.sources.base import FrameSource, SourceError, SourceFrame
from depthpose.sources.reader import FrameReader

#: A source that delivers no frame for this long fails the collection (seconds).
NO_FRAME_TIMEOUT_S = 10.0


def _frames(source: FrameSource, *, stop: Callable[[], bool] | None, timeout_s: float) -> Iterator[SourceFrame]:
    """The source's frames through a :class:`FrameReader`: a source that stalls fails, in one line."""
    reader = FrameReader(source, capacity=4)
    waited_since = time.monotonic()
    try:
        while stop is None or not stop():
            frame = reader.take(0.25)
            if frame is not None:
                waited_since = time.monotonic()
                yield frame
                continue
            if reader.finished:
                if reader.error is not None:
                    raise SourceError(f"the source failed: {reader.error}")
                return
            if time.monotonic() - waited_since > timeout_s:
                raise SourceError(f"the source delivered no frame for {timeout_s:g} s")
    finally:
        reader.stop()


def _checked(frame: SourceFrame, intrinsics: Intrinsics) -> np.ndarray:
    depth = np.asarray(frame.depth)
    if depth.dtype != np.uint16 or depth.shape != intrinsics.shape:
        raise SourceError(
            f"the source gave a {depth.shape} {depth.dtype} frame; its intrinsics are for {intrinsics.shape} uint16"
        )
    return depth


def collect_recording(
    source: FrameSource,
    *,
    seconds: float | None = None,
    max_frames: int | None = None,
    background: np.ndarray | None = None,
    meta: dict | None = None,
    progress: Callable[[int, float], None] | None = None,
    stop: Callable[[], bool] | None = None,
    timeout_s: float = NO_FRAME_TIMEOUT_S,
) -> Recording:
    """Read ``source`` into a :class:`Recording` until it ends, ``seconds`` of it or ``max_frames``.

    Timestamps are the source's own (``timestamp_s``; else its capture times, else the time each
    frame arrived), so a recording of a file source has the file's.  A frame whose timestamp
    does not increase is left out.  ``progress(frames, seconds)`` is called after each frame;
    ``stop()`` ends the reading early (Ctrl-C).  ``background`` (default: the source's) is
    stored with the frames.
    """
    depth: list[np.ndarray] = []
    stamps: list[float] = []
    for frame in _frames(source, stop=stop, timeout_s=timeout_s):
        if frame.timestamp_s is not None:
            t = frame.timestamp_s
        elif frame.t_capture_ns is not None:
            t = frame.t_capture_ns / 1e9
        else:
            t = time.time()
        if stamps and t <= stamps[-1]:
            continue
        if seconds is not None and stamps and t - stamps[0] >= seconds:
            break
        depth.append(_checked(frame, source.intrinsics))
        stamps.append(t)
        if progress is not None:
            progress(len(depth), t - stamps[0])
        if max_frames is not None and len(depth) >= max_frames:
            break
    if not depth:
        raise SourceError("the source gave no frame")
    return Recording(
        depth=np.stack(depth),
        timestamps=np.array(stamps),
        intrinsics=source.intrinsics,
        background=source.background if background is None else background,
        meta=dict(meta or {}),
    )


def median_background(frames: np.ndarray) -> np.ndarray:
    """The empty scene: per pixel, the median of the valid readings (non-zero) of ``frames``.

    Parameters
    ----------
    frames : (N, H, W) uint16
        Millimetres, 0 = no reading.

    Returns
    -------
    (H, W) uint16
        The median rounded to the millimetre (of an even count, the mean of the middle two);
        0 where no frame had a reading.
    """
    frames = np.asarray(frames)
    if frames.dtype != np.uint16 or frames.ndim != 3 or frames.shape[0] < 1:
        raise ValueError(f"`frames` must be (N, H, W) uint16 with N >= 1, got {frames.shape} {frames.dtype}")
    # Strategy: no reading becomes NaN, which nanmedian skips; a pixel never read stays NaN, then 0.
    values = np.where(frames > 0, frames.astype(np.float32), np.float32(np.nan))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # "All-NaN slice": a pixel never read
        median = np.nanmedian(values, axis=0)
    return np.where(np.isfinite(median), np.rint(median), 0).astype(np.uint16)


def background_recording(background: np.ndarray, intrinsics: Intrinsics, *, frames: int, meta: dict) -> Recording:
    """A background file's recording (the module docstring)."""
    return Recording(
        depth=background[None],
        timestamps=np.zeros(1),
        intrinsics=intrinsics,
        background=background,
        meta={**meta, "kind": "background", "frames": int(frames)},
    )


def load_background(path: str | Path, intrinsics: Intrinsics | None = None) -> np.ndarray:
    """The ``background`` of a background file (or of any recording that has one).

    With ``intrinsics``, its size must be theirs.  Every problem raises :class:`SourceError`
    naming the file.
    """
    try:
        recording = Recording.load(path)
    except RecordingError as exc:
        raise SourceError(f"background {exc}") from None
    if recording.background is None:
        raise SourceError(
            f"background {path}: the recording has no background (make one with depthpose record --background)"
        )
    if intrinsics is not None and recording.background.shape != intrinsics.shape:
        h, w = recording.background.shape
        raise SourceError(f"background {path}: {w}x{h}, the camera's images are {intrinsics.width}x{intrinsics.height}")
    return recording.background
