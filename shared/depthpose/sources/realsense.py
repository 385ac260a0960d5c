"""Intel RealSense (D400 family, L515): live cameras and ``.bag`` / ``.db3`` recordings, through pyrealsense2.

``realsense`` opens the first camera connected, ``realsense:SERIAL`` the one with that serial
number, ``realsense:FILE.bag`` / ``realsense:FILE.db3`` a recording (the RealSense Viewer and
``rs.recorder`` write them; librealsense 2.5x writes ``.db3``).  pyrealsense2 is the extra
``pip install 'depthpose[realsense]'``; its wheel needs libusb (Debian: ``apt-get install
libusb-1.0-0``).

Depth comes from the depth stream through an ordinary ``rs.pipeline`` (a recording through
``rs.config().enable_device_from_file``, played back frame by frame, not in real time), in
the device's depth units (``get_depth_scale()``, usually 1 mm) converted to millimetres; the
intrinsics are the stream profile's.  RealSense's camera frame has +X right and +Y down, ours
+X left and +Y up: the pixel grid, and so ``fx, fy, ppx, ppy``, are the same.  A depth stream
with Brown-Conrady distortion is resampled to the pinhole grid
(:class:`depthpose.sources.distortion.Undistorter`); D400 depth streams report zero coefficients.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from depthpose.camera import Intrinsics
from depthpose.recording import Recording
from depthpose.sources.base import SourceError, SourceFrame, missing_sdk
from depthpose.sources.distortion import Undistorter

log = logging.getLogger(__name__)

#: Recording files the SDK plays back.
SUFFIXES: tuple[str, ...] = (".bag", ".db3")
#: How long one wait for a frame lasts (ms); the stall itself is capture's to report.
WAIT_MS = 1000


def import_pyrealsense2(spec: str = "realsense") -> ModuleType:
    """The pyrealsense2 module, or a :class:`SourceError` that says what to install."""
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        error = missing_sdk(spec, "realsense", "pyrealsense2", exc)
        if "libusb" in str(exc):
            error = SourceError(f"{error} (the wheel needs libusb: apt-get install libusb-1.0-0)")
        raise error from None
    return rs


def connected_serials(rs: ModuleType) -> list[str]:
    """Serial numbers of the RealSense cameras connected."""
    return [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]


def check_connected(rs: ModuleType, spec: str, serial: str | None) -> str:
    """The serial of the camera to open (``serial``, or the first connected); :class:`SourceError` if none is."""
    serials = connected_serials(rs)
    if serial is not None and serial not in serials:
        raise SourceError(f"{spec}: no camera with serial {serial}; connected: {', '.join(serials) or 'none'}")
    if not serials:
        raise SourceError(
            f"{spec}: no RealSense camera connected (plugged in, on a USB 3 port, readable by this user?)"
        )
    return serial or serials[0]


class RealSenseSource:
    """A RealSense camera or recording as a source (see the module docstring).

    Parameters
    ----------
    serial : str, optional
        A live camera's serial number (default: the first camera found).
    path : path, optional
        A ``.bag`` or ``.db3`` recording instead of a camera.
    fps : float, optional
        A recording: publish at this rate instead of its timestamps.
    loop : bool
        A recording: start again after the last frame.
    """

    def __init__(
        self,
        *,
        serial: str | None = None,
        path: str | Path | None = None,
        fps: float | None = None,
        loop: bool = False,
    ) -> None:
        if serial is not None and path is not None:
            raise ValueError("give a serial or a recording, not both")
        self.spec = "realsense" + (f":{serial}" if serial else f":{path}" if path else "")
        self.path = Path(path) if path is not None else None
        rs = self._rs = import_pyrealsense2(self.spec)
        if fps is not None and not fps > 0:
            raise ValueError(f"`fps` must be > 0, got {fps!r}")
        self.fps = fps
        self.loop = loop
        self._config = rs.config()
        if self.path is not None:
            if self.path.suffix.lower() not in SUFFIXES:
                raise SourceError(f"{self.spec}: RealSense recordings are .bag or .db3 files")
            if not self.path.is_file():
                raise SourceError(f"{self.spec}: no such file")
            self._config.enable_device_from_file(str(self.path), repeat_playback=False)
        else:
            self._config.enable_device(check_connected(rs, self.spec, serial))
        self._config.enable_stream(rs.stream.depth)
        self._pipeline = rs.pipeline()
        self._running = False
        profile = self._start()
        device = profile.get_device()
        stream = profile.get_stream(rs.stream.depth).as_video_stream_profile()
        got = stream.get_intrinsics()
        self.intrinsics = Intrinsics(fx=got.fx, fy=got.fy, cx=got.ppx, cy=got.ppy, width=got.width, height=got.height)
        self.depth_scale = float(device.first_depth_sensor().get_depth_scale())
        self._step_s = 1.0 / (fps or stream.fps() or 30)
        self._undistort: Undistorter | None = None
        coefficients = [float(c) for c in got.coeffs]
        if any(coefficients):
            if got.model == rs.distortion.brown_conrady:
                self._undistort = Undistorter(self.intrinsics, coefficients)
            else:
                log.warning(
                    "%s: depth distortion %s %s is not modelled; the images are used as pinhole ones",
                    self.spec,
                    got.model,
                    coefficients,
                )
        name = device.get_info(rs.camera_info.name) if device.supports(rs.camera_info.name) else "RealSense"
        self.meta = {
            "device": name,
            "serial": device.get_info(rs.camera_info.serial_number)
            if device.supports(rs.camera_info.serial_number)
            else "",
            "depth_scale_m": self.depth_scale,
            "distortion": str(got.model).rsplit(".", 1)[-1] + (", undistorted" if self._undistort else ""),
        }
        self.background: np.ndarray | None = None

    def _start(self) -> Any:
        rs = self._rs
        try:
            if self.path is not None:
                # Not in real time (every frame, as fast as it is read), set before the playback
                # starts: set after, the first frames play in real time and may be dropped.
                resolved = self._config.resolve(rs.pipeline_wrapper(self._pipeline))
                resolved.get_device().as_playback().set_real_time(False)
            profile = self._pipeline.start(self._config)
        except RuntimeError as exc:
            raise SourceError(f"{self.spec}: cannot open: {exc}") from None
        self._running = True
        return profile

    def _millimetres(self, raw: np.ndarray) -> np.ndarray:
        if abs(self.depth_scale - 0.001) < 1e-9:  # 1 mm units (float32 0.001): the values as they are
            depth = raw.astype(np.uint16, copy=True)
        else:
            depth = np.clip(np.rint(raw * (self.depth_scale * 1000.0)), 0, 65535).astype(np.uint16)
        return self._undistort(depth) if self._undistort is not None else depth

    def frames(self) -> Iterator[SourceFrame]:
        rs = self._rs
        lap_offset = 0.0
        first: float | None = None
        last_due = 0.0
        k = 0
        while True:
            if not self._running:
                self._start()
            ok, frames = self._pipeline.try_wait_for_frames(WAIT_MS)
            if not ok:
                if self.path is None:
                    continue  # a live camera late: keep waiting (capture reports the stall)
                playback = self._pipeline.get_active_profile().get_device().as_playback()
                if playback.current_status() != rs.playback_status.stopped:
                    continue
                self._pipeline.stop()  # the end of the recording
                self._running = False
                if not self.loop or k == 0:
                    return
                lap_offset += last_due + self._step_s
                first, k = None, 0
                continue
            depth_frame = frames.get_depth_frame()
            if not depth_frame:
                continue
            depth = self._millimetres(np.asanyarray(depth_frame.get_data()))
            t_ms = float(depth_frame.get_timestamp())
            if self.path is None:
                domain = depth_frame.get_frame_timestamp_domain()
                on_host_clock = domain in (rs.timestamp_domain.system_time, rs.timestamp_domain.global_time)
                yield SourceFrame(
                    depth, t_capture_ns=int(t_ms * 1e6) if on_host_clock else None, timestamp_s=t_ms / 1000.0
                )
                continue
            first = t_ms if first is None else first
            due = (t_ms - first) / 1000.0 if self.fps is None else k * self._step_s
            last_due = due
            k += 1
            yield SourceFrame(depth, due_s=lap_offset + due, timestamp_s=lap_offset + t_ms / 1000.0)

    def close(self) -> None:
        if self._running:
            self._running = False
            try:
                self._pipeline.stop()
            except RuntimeError:
                pass


def write_db3(recording: Recording, path: str | Path, *, fps: int | None = None) -> Path:
    """Write the frames of a recording as a RealSense ``.db3`` recording, through the SDK itself.

    A software device (``rs.software_device``) with one depth sensor of the recording's
    intrinsics (no distortion) and 1 mm depth units plays the frames, with their timestamps,
    into ``rs.recorder`` (which writes only ``.db3``).  What RealSense cameras write, without
    one: for tests, and to feed a deployment a known sequence through the RealSense source.
    The SDK keeps timestamps to the microsecond.
    """
    rs = import_pyrealsense2("realsense")
    path = Path(path)
    if path.suffix != ".db3":
        raise ValueError(f"the RealSense recorder writes .db3 files only, got {path}")
    height, width = recording.shape
    steps = np.diff(recording.timestamps)
    rate = fps or (int(round(1.0 / float(np.median(steps)))) if steps.size else 30)
    device = rs.software_device()
    sensor = device.add_sensor("Depth")
    intrinsics = rs.intrinsics()
    intrinsics.width, intrinsics.height = width, height
    intrinsics.fx, intrinsics.fy = recording.intrinsics.fx, recording.intrinsics.fy
    intrinsics.ppx, intrinsics.ppy = recording.intrinsics.cx, recording.intrinsics.cy
    intrinsics.model = rs.distortion.none
    intrinsics.coeffs = [0.0] * 5
    stream = rs.video_stream()
    stream.type, stream.index, stream.uid = rs.stream.depth, 0, 0
    stream.width, stream.height, stream.fps, stream.bpp = width, height, rate, 2
    stream.fmt, stream.intrinsics = rs.format.z16, intrinsics
    profile = sensor.add_video_stream(stream).as_video_stream_profile()
    sensor.add_read_only_option(rs.option.depth_units, 0.001)
    recorder = rs.recorder(str(path), device)
    queue = rs.frame_queue(len(recording) + 1)
    sensor.open(profile)
    sensor.start(queue)
    try:
        for k in range(len(recording)):
            frame = rs.software_video_frame()
            frame.pixels = np.ascontiguousarray(recording.depth[k])
            frame.bpp, frame.stride = 2, 2 * width
            frame.timestamp = float(recording.timestamps[k]) * 1000.0  # ms
            frame.domain = rs.timestamp_domain.hardware_clock
            frame.frame_number = k
            frame.profile = profile
            sensor.on_video_frame(frame)
    finally:
        sensor.stop()
        sensor.close()
        del recorder  # the recorder writes the file when it goes
    return path
