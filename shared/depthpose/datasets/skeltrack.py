"""Skeltrack's test frames: 12 real Kinect v1 depth images of a close upper body, as a recording."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from depthpose.camera import KINECT
from depthpose.recording import Recording, RecordingError

#: Skeltrack's test frames: ``depth-data-<number>``, raw little-endian uint16 millimetres.
_SKELTRACK_NAME = re.compile(r"depth-data-(\d+)")
SKELTRACK_SHAPE = (480, 640)


def read_skeltrack(directory: str | os.PathLike, *, fps: float = 30.0) -> Recording:
    """The real Kinect v1 frames of Skeltrack's test resources as a :class:`Recording`.

    Parameters
    ----------
    directory : path
        Holds ``depth-data-<number>`` files: 640x480 raw little-endian uint16
        millimetres, no header, background already removed (0 = no data).
    fps : float
        Frame rate of the synthetic timestamps.

    Returns
    -------
    Recording
        Frames sorted by the number in their names (numerically), timestamps ``k / fps``,
        intrinsics :data:`depthpose.camera.KINECT` (N. Burrus's calibration; the files
        carry none), no background and no joints.

    Notes
    -----
    The numbers in the names look like microsecond clock readings (sorted, seconds to
    minutes apart, and ``82823944`` far from the others, from another session), so the
    frames are independent snapshots, not a video: the timestamps are synthetic.
    """
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"`fps` must be positive, got {fps!r}")
    directory = Path(directory)
    if not directory.is_dir():
        raise RecordingError(f"{directory}: no such directory")
    found = sorted(
        (int(m.group(1)), p) for p in directory.iterdir() if (m := _SKELTRACK_NAME.fullmatch(p.name)) and p.is_file()
    )
    if not found:
        raise RecordingError(f"{directory}: no depth-data-<number> files")
    expected = SKELTRACK_SHAPE[0] * SKELTRACK_SHAPE[1] * 2
    frames = []
    for _, path in found:
        size = path.stat().st_size
        if size != expected:
            raise RecordingError(
                f"{path}: {size} bytes, expected {expected} ({SKELTRACK_SHAPE[1]}x{SKELTRACK_SHAPE[0]} uint16)"
            )
        frames.append(np.fromfile(path, dtype="<u2").reshape(SKELTRACK_SHAPE))
    meta = {
        "source": "Skeltrack test resources (github.com/joaquimrocha/Skeltrack, tests/resources): "
        "real Microsoft Kinect v1 depth frames",
        "licence": "LGPL-3.0",
        "camera": "kinect",
        "intrinsics": "N. Burrus's Kinect v1 calibration (depthpose.camera.KINECT); the files carry none",
        "files": [p.name for _, p in found],
        "frame_order": "by the number in the file name",
        "timestamps": f"synthetic, 1/{fps:g} s apart: the frames are snapshots, not a video",
        "background_removed": True,
        "mirrored": "unknown",
    }
    return Recording(
        depth=np.stack(frames).astype(np.uint16), timestamps=np.arange(len(frames)) / fps, intrinsics=KINECT, meta=meta
    )
