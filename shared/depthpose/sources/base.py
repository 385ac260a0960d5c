"""The source protocol: what capture, ``track`` and ``record`` need of a source of depth frames.

A source is anything with the attributes and methods of :class:`FrameSource` (a plug-in need
not inherit from anything).  Depth is uint16 millimetres with 0 for no reading, on a pinhole
image grid (a source with lens distortion resamples its images first:
:mod:`depthpose.sources.distortion`), in the camera convention of :mod:`depthpose.camera`.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from depthpose.camera import Intrinsics


def one_line(text: str) -> str:
    """``text`` with its line breaks and runs of spaces as single spaces (an SDK's message may have several lines)."""
    return " ".join(text.split())


class SourceError(ValueError):
    """A source that cannot be opened or read; the message is one line that says what to do."""

    def __init__(self, message: str) -> None:
        super().__init__(one_line(message))


def missing_sdk(spec: str, extra: str, module: str, exc: BaseException) -> SourceError:
    """The one-line error of a source whose SDK does not import."""
    return SourceError(
        f"`{spec}` needs the {extra} extra: pip install 'depthpose[{extra}]' ({module} does not import: {exc})"
    )


@dataclass(frozen=True, eq=False)
class SourceFrame:
    """One frame of a source."""

    depth: np.ndarray  # (H, W) uint16 millimetres, 0 = no reading
    #: When to publish it, seconds after the stream's start (None: at once, a live camera).
    due_s: float | None = None
    #: When it was captured, Unix time in ns (None: when capture publishes it).
    t_capture_ns: int | None = None
    #: Its time on the source's own clock, seconds (a recording's or device's timestamp; None: unknown).
    timestamp_s: float | None = None


@runtime_checkable
class FrameSource(Protocol):
    """What capture needs of a source of depth frames."""

    intrinsics: Intrinsics
    background: np.ndarray | None  # (H, W) uint16 millimetres of the empty scene, or None

    def frames(self) -> Iterator[SourceFrame]:
        """The frames, in order; the iterator ends when the source does.  May block (a camera)."""
        ...

    def close(self) -> None:
        """Release the device or file."""
        ...
