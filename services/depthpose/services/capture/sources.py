"""Where capture's frames come from: the simulator, a recording, or a plug-in (a real camera).

A source is anything with the attributes and methods of :class:`FrameSource`.  Capture
publishes each :class:`SourceFrame` its ``frames()`` yields, at the frame's ``due_s`` (or at
once when that is None, as for a live camera that paces itself).

Plug-in point for real cameras
------------------------------
``depthpose service capture --plugin MODULE:FACTORY [--plugin-option KEY=VALUE ...]`` imports
``MODULE`` and calls ``FACTORY(options)`` with the options as a ``dict[str, str]``; it must
return a :class:`FrameSource`.  A minimal Kinect driver::

    # mycamera.py (importable: on PYTHONPATH or installed)
    from depthpose.camera import KINECT
    from depthpose.services.capture.sources import SourceFrame

    class KinectSource:
        intrinsics = KINECT             # the depth image's pinhole intrinsics
        background = None               # or an (H, W) uint16 frame of the empty scene

        def __init__(self, options):
            self.device = open_device(int(options.get("index", "0")))

        def frames(self):
            while True:                 # blocks on the device: no due time
                depth_mm, t_ns = self.device.read()     # (480, 640) uint16 mm, 0 = no reading
                yield SourceFrame(depth_mm, t_capture_ns=t_ns)

        def close(self):
            self.device.close()

    def make_source(options):
        return KinectSource(options)

and run ``depthpose service capture --plugin mycamera:make_source --plugin-option index=0``.
Depth must be uint16 millimetres with 0 for no reading, in the camera frame convention of
:mod:`depthpose.camera`; without a background the features stage keeps every reading in
range as foreground, so a background frame (the scene without the person) matters.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from depthpose.camera import Intrinsics
from depthpose.recording import Recording


@dataclass(frozen=True, eq=False)
class SourceFrame:
    """One frame of a source."""

    depth: np.ndarray  # (H, W) uint16 millimetres, 0 = no reading
    #: When to publish it, seconds after the stream's start (None: at once).
    due_s: float | None = None
    #: When it was captured, Unix time in ns (None: when capture publishes it).
    t_capture_ns: int | None = None


@runtime_checkable
class FrameSource(Protocol):
    """What capture needs of a source of depth frames."""

    intrinsics: Intrinsics
    background: np.ndarray | None  # (H, W) uint16 millimetres of the empty scene, or None

    def frames(self) -> Iterator[SourceFrame]:
        """The frames, in order; the iterator ends when the source does."""
        ...

    def close(self) -> None:
        """Release the device or file."""
        ...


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
    def from_file(cls, path: str | Path, **kwargs) -> RecordingSource:
        return cls(Recording.load(path), **kwargs)

    def frames(self) -> Iterator[SourceFrame]:
        lap = 0
        while True:
            for k in range(len(self.recording)):
                yield SourceFrame(self.recording.depth[k], due_s=lap * self._period + float(self._times[k]))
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


def plugin_source(spec: str, options: dict[str, str]) -> FrameSource:
    """The source a plug-in factory ``MODULE:FACTORY`` makes from ``options`` (module docstring)."""
    module_name, _, factory_name = spec.partition(":")
    if not module_name or not factory_name:
        raise ValueError(f"`plugin` must be MODULE:FACTORY, got {spec!r}")
    try:
        factory = getattr(importlib.import_module(module_name), factory_name)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"cannot load the capture plug-in {spec!r}: {exc}") from None
    source = factory(dict(options))
    if not isinstance(source, FrameSource):
        raise ValueError(
            f"capture plug-in {spec!r} returned a {type(source).__name__}, which lacks "
            "intrinsics, background, frames() or close()"
        )
    return source
