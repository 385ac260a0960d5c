"""Sources of recorded and simulated frames: a recording file, a clip through the simulator."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from depthpose.recording import Recording, RecordingError
from depthpose.sources.base import SourceError, SourceFrame


class RecordingSource:
    """The frames of a :class:`Recording`, at its own pace or at ``fps``, optionally looping.

    Parameters
    ----------
    recording : Recording
    fps : float, optional
        Publish at this frame rate; by default at the recording's timestamps.
    loop : bool
        Start again after the last frame (the next loop follows one frame interval later).
    """

    def __init__(self, recording: Recording, *, fps: float | None = None, loop: bool = True) -> None:
        if fps is not None and not fps > 0:
            raise ValueError(f"`fps` must be > 0, got {fps!r}")
        self.recording = recording
        self.intrinsics = recording.intrinsics
        self.background = recording.background
        n = len(recording)
        if fps is None:
            step = float(np.median(np.diff(recording.timestamps))) if n > 1 else 1 / 30
            self._times = recording.timestamps - recording.timestamps[0]
        else:
            step = 1.0 / fps
            self._times = np.arange(n) * step
        self._period = float(self._times[-1]) + step
        self.loop = loop

    @classmethod
    def from_file(cls, path: str | Path, **kwargs: Any) -> RecordingSource:
        """The source of a recording file; a file that cannot be read raises :class:`SourceError`."""
        try:
            return cls(Recording.load(path), **kwargs)
        except RecordingError as exc:
            raise SourceError(str(exc)) from None

    def frames(self) -> Iterator[SourceFrame]:
        lap = 0
        timestamps = self.recording.timestamps
        while True:
            for k in range(len(self.recording)):
                yield SourceFrame(
                    self.recording.depth[k],
                    due_s=lap * self._period + float(self._times[k]),
                    timestamp_s=float(timestamps[k]) + lap * self._period,
                )
            if not self.loop:
                return
            lap += 1

    def close(self) -> None:
        pass


def simulated_source(
    motion: str,
    *,
    camera: str = "sr4000",
    actor: str = "male1591",
    fps: float = 30.0,
    seconds: float | None = None,
    seed: int = 0,
    loop: bool = True,
    data_dir: str | Path | None = None,
) -> RecordingSource:
    """A motion clip simulated through a camera preset (:func:`depthpose.sim.simulate.simulate_clip`).

    The clip is rendered once, up front (a few seconds for a CMU clip), then streamed at
    ``fps``, looping.

    Parameters
    ----------
    motion : str
        A CMU clip name (``02_05``), an ``.amc`` or a ``.bvh`` file.
    camera : str
        Camera preset; its sensor model of the same name.
    actor : str
        The actor's body mesh.
    seconds : float, optional
        Only the clip's first seconds.
    """
    from depthpose.body import load_body_model
    from depthpose.camera import camera_preset
    from depthpose.motion.files import load_motion
    from depthpose.sim.sensor import sensor_preset
    from depthpose.sim.simulate import simulate_clip

    body = load_body_model(data_dir, actor)
    clip = load_motion(motion, body.rest_joints, data_dir=data_dir, fps=fps)
    if seconds is not None:
        clip = clip.slice_time(0.0, seconds)
    recording = simulate_clip(
        clip, body, camera_preset(camera), sensor_preset(camera), seed=seed, meta={"camera": camera}
    )
    return RecordingSource(recording, fps=fps, loop=loop)
