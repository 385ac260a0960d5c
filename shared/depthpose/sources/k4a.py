"""Azure Kinect (and Orbbec Femto) depth: ``.mkv`` recordings through PyAV, live devices through pyk4a.

Recordings (``k4a:FILE.mkv``, as ``k4arecorder`` or the SDK's recorder writes them) are
Matroska files: a video track titled ``DEPTH`` (codec ``b16g``: 16-bit big-endian
millimetres, which FFmpeg decodes as ``gray16be``), ``COLOR``, ``IR``, an IMU track and the
device calibration as the attachment ``calibration.json``.  PyAV (``pip install
'depthpose[k4a]'``, FFmpeg inside the wheel) reads them; the Azure Kinect SDK is not needed.

The calibration holds the depth camera's intrinsics normalised to its 1024x1024 sensor and
its lens distortion (Brown-Conrady with rational radial terms); :func:`depth_calibration`
turns them into the intrinsics of the recording's depth mode exactly as the SDK does
(``transformation_get_mode_specific_depth_camera_calibration``: scale, crop offset, and the
half-pixel shift to pixel-centred coordinates).  The depth images are then resampled to the
pinhole grid (:class:`depthpose.sources.distortion.Undistorter`).

Live devices (``k4a``) need Microsoft's Azure Kinect SDK (libk4a) and ``pyk4a``; the
``pyk4a-bundle`` wheel, which ships libk4a, does not import with numpy 2, so ``k4a`` fails
with one line where it is not usable.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from depthpose.camera import Intrinsics
from depthpose.sources.base import SourceError, SourceFrame, missing_sdk
from depthpose.sources.distortion import Undistorter

log = logging.getLogger(__name__)

#: Per depth mode: the sensor resolution the calibration is scaled to, the crop offset and
#: the image size (the Azure Kinect SDK's table, src/transformation/mode_specific_calibration.c).
DEPTH_MODES: dict[str, tuple[tuple[int, int], tuple[int, int], tuple[int, int]]] = {
    "NFOV_2X2BINNED": ((512, 512), (96, 90), (320, 288)),
    "NFOV_UNBINNED": ((1024, 1024), (192, 180), (640, 576)),
    "WFOV_2X2BINNED": ((512, 512), (0, 0), (512, 512)),
    "WFOV_UNBINNED": ((1024, 1024), (0, 0), (1024, 1024)),
}
_BROWN_CONRADY = "CALIBRATION_LensDistortionModelBrownConrady"


def depth_calibration(calibration: str | bytes, depth_mode: str) -> tuple[Intrinsics, np.ndarray, float]:
    """The depth camera's intrinsics, OpenCV distortion coefficients and metric radius.

    Parameters
    ----------
    calibration : str or bytes
        The device calibration JSON (a recording's ``calibration.json`` attachment, or
        ``k4a_device_get_raw_calibration``).
    depth_mode : str
        ``NFOV_UNBINNED``, ``NFOV_2X2BINNED``, ``WFOV_UNBINNED`` or ``WFOV_2X2BINNED``.

    Returns
    -------
    intrinsics : Intrinsics
        Pixels of the mode's depth image, (0, 0) the centre of the top-left pixel.
    coefficients : (8,) float64
        OpenCV's ``k1, k2, p1, p2, k3, k4, k5, k6`` (the JSON stores ``p2`` before ``p1``).
    metric_radius : float
        The normalised radius the model is valid within (0: no limit).
    """
    mode = depth_mode.removeprefix("K4A_DEPTH_MODE_")
    if mode not in DEPTH_MODES:
        raise SourceError(f"depth mode {depth_mode!r} has no depth image (expected one of {', '.join(DEPTH_MODES)})")
    try:
        cameras = json.loads(calibration)["CalibrationInformation"]["Cameras"]
        (camera,) = [c for c in cameras if c.get("Purpose") == "CALIBRATION_CameraPurposeDepth"]
        model = camera["Intrinsics"]["ModelType"]
        values = [float(v) for v in camera["Intrinsics"]["ModelParameters"]]
        metric_radius = float(camera.get("MetricRadius", 0.0))
        sensor = (int(camera["SensorWidth"]), int(camera["SensorHeight"]))
    except (ValueError, KeyError, TypeError) as exc:
        raise SourceError(
            f"not an Azure Kinect calibration with one depth camera: {type(exc).__name__}: {exc}"
        ) from None
    if model != _BROWN_CONRADY:
        raise SourceError(f"the depth camera's lens model is {model}; only {_BROWN_CONRADY} is supported")
    if len(values) < 14 or sensor != (1024, 1024):
        raise SourceError(f"unexpected depth calibration: {len(values)} parameters, sensor {sensor[0]}x{sensor[1]}")
    cx, cy, fx, fy, k1, k2, k3, k4, k5, k6, codx, cody, p2, p1 = values[:14]
    if codx or cody:
        raise SourceError(f"a centre of distortion off the principal point ({codx}, {cody}) is not supported")
    (scale_w, scale_h), (crop_x, crop_y), (width, height) = DEPTH_MODES[mode]
    intrinsics = Intrinsics(
        fx=fx * scale_w,
        fy=fy * scale_h,
        cx=cx * scale_w - crop_x - 0.5,  # 0-cornered -> pixel-centred
        cy=cy * scale_h - crop_y - 0.5,
        width=width,
        height=height,
    )
    return intrinsics, np.array([k1, k2, p1, p2, k3, k4, k5, k6], dtype=np.float64), metric_radius


def _depth_mode_of_size(width: int, height: int) -> str:
    for mode, (_, _, size) in DEPTH_MODES.items():
        if size == (width, height):
            return mode
    raise SourceError(f"a {width}x{height} depth track matches no Azure Kinect depth mode")


def import_av(spec: str = "k4a") -> ModuleType:
    """The av (PyAV) module, or a :class:`SourceError` that says what to install."""
    try:
        import av
    except ImportError as exc:
        raise missing_sdk(spec, "k4a", "av", exc) from None
    return av


def import_pyk4a() -> ModuleType:
    """The pyk4a module (live devices), or a :class:`SourceError` that says what is missing."""
    try:
        import pyk4a
    except Exception as exc:  # ImportError, or pyk4a-bundle's numpy 1 extension under numpy 2
        raise SourceError(
            "`k4a` (a live Azure Kinect) needs Microsoft's Azure Kinect SDK and pyk4a (pip install pyk4a), "
            f"which do not import here ({type(exc).__name__}: {exc}); record with k4arecorder and use k4a:FILE.mkv"
        ) from None
    return pyk4a


class K4aRecordingSource:
    """The depth frames of an Azure Kinect recording (``k4a:FILE.mkv``), undistorted.

    Parameters
    ----------
    path : path
        The ``.mkv`` file.
    fps : float, optional
        Publish at this rate; by default at the recording's timestamps.
    loop : bool
        Start again after the last frame.
    undistort : bool
        Resample to the pinhole grid (default).  Without, the frames are the file's.
    """

    def __init__(self, path: str | Path, *, fps: float | None = None, loop: bool = False, undistort: bool = True):
        self.spec = f"k4a:{path}"
        self.path = Path(path)
        self._av = import_av(self.spec)
        if not self.path.is_file():
            raise SourceError(f"{self.spec}: no such file")
        if fps is not None and not fps > 0:
            raise ValueError(f"`fps` must be > 0, got {fps!r}")
        container = self._open()
        try:
            stream = self._depth_stream(container)
            attachments = [s for s in container.streams if s.type == "attachment" and s.name == "calibration.json"]
            if not attachments:
                raise SourceError(f"{self.spec}: no calibration.json attachment (not an Azure Kinect recording?)")
            width, height = stream.codec_context.width, stream.codec_context.height
            mode = stream.metadata.get("K4A_DEPTH_MODE") or _depth_mode_of_size(width, height)
            try:
                intrinsics, coefficients, radius = depth_calibration(bytes(attachments[0].data), mode)
            except SourceError as exc:
                raise SourceError(f"{self.spec}: {exc}") from None
            if intrinsics.shape != (height, width):
                raise SourceError(
                    f"{self.spec}: depth mode {mode} is {intrinsics.width}x{intrinsics.height}, "
                    f"the depth track {width}x{height}"
                )
            rate = stream.average_rate or stream.guessed_rate
            self._step_s = 1.0 / fps if fps else (1.0 / float(rate) if rate else 1 / 30)
            self.meta = {
                "device": container.metadata.get("title", "Azure Kinect"),
                "serial": container.metadata.get("K4A_DEVICE_SERIAL_NUMBER", ""),
                "depth_mode": mode,
                "distortion": "brown-conrady, undistorted" if undistort else "brown-conrady, not undistorted",
            }
        finally:
            container.close()
        self.intrinsics = intrinsics
        self.distortion = coefficients
        self.metric_radius = radius
        self.background: np.ndarray | None = None
        self._undistort = Undistorter(intrinsics, coefficients, metric_radius=radius) if undistort else None
        self.fps = fps
        self.loop = loop

    def _open(self) -> Any:
        try:
            return self._av.open(str(self.path))
        except (self._av.error.FFmpegError, OSError) as exc:
            raise SourceError(f"{self.spec}: cannot read the file: {exc}") from None

    def _depth_stream(self, container: Any) -> Any:
        streams = [s for s in container.streams.video if s.metadata.get("title") == "DEPTH"]
        if not streams:
            raise SourceError(f"{self.spec}: no DEPTH track (recorded without depth?)")
        return streams[0]

    def frames(self) -> Iterator[SourceFrame]:
        lap_offset = 0.0
        while True:
            container = self._open()
            try:
                stream = self._depth_stream(container)
                first: float | None = None
                last = 0.0
                k = 0
                for packet in container.demux(stream):
                    for frame in packet.decode():
                        t = float(frame.pts * stream.time_base) if frame.pts is not None else k * self._step_s
                        first = t if first is None else first
                        due = (t - first) if self.fps is None else k * self._step_s
                        last = due
                        depth = np.ascontiguousarray(frame.to_ndarray(), dtype=np.uint16)
                        if self._undistort is not None:
                            depth = self._undistort(depth)
                        yield SourceFrame(depth, due_s=lap_offset + due, timestamp_s=lap_offset + t)
                        k += 1
            finally:
                container.close()
            if not self.loop or k == 0:
                return
            lap_offset += last + self._step_s

    def close(self) -> None:
        pass


class K4aDeviceSource:
    """A live Azure Kinect through pyk4a (needs the Azure Kinect SDK; not testable without one).

    The depth camera runs in ``depth_mode`` (default NFOV_UNBINNED, 640x576) at ``fps`` (5, 15
    or 30); the images are undistorted as those of a recording, with the device's calibration.
    """

    def __init__(self, *, depth_mode: str = "NFOV_UNBINNED", fps: int = 30, device_id: int = 0) -> None:
        pyk4a = import_pyk4a()
        if depth_mode not in DEPTH_MODES:
            raise SourceError(f"`k4a`: depth mode must be one of {', '.join(DEPTH_MODES)}, got {depth_mode!r}")
        rates = {5: pyk4a.FPS.FPS_5, 15: pyk4a.FPS.FPS_15, 30: pyk4a.FPS.FPS_30}
        if fps not in rates:
            raise SourceError(f"`k4a`: fps must be 5, 15 or 30, got {fps}")
        config = pyk4a.Config(
            color_resolution=pyk4a.ColorResolution.OFF,
            depth_mode=getattr(pyk4a.DepthMode, depth_mode),
            camera_fps=rates[fps],
            synchronized_images_only=False,
        )
        self._device = pyk4a.PyK4A(config, device_id=device_id)
        try:
            self._device.start()
            calibration = self._device.calibration_raw
        except Exception as exc:  # pyk4a's K4AException: no device, or busy
            raise SourceError(f"`k4a`: cannot open Azure Kinect {device_id}: {exc}") from None
        self.intrinsics, coefficients, radius = depth_calibration(calibration, depth_mode)
        self._undistort = Undistorter(self.intrinsics, coefficients, metric_radius=radius)
        self.background: np.ndarray | None = None
        self.meta = {"device": "Azure Kinect", "depth_mode": depth_mode, "distortion": "brown-conrady, undistorted"}

    def frames(self) -> Iterator[SourceFrame]:
        import time

        while True:
            capture = self._device.get_capture()  # blocks until the next capture
            if capture.depth is None:
                continue
            t_ns = time.time_ns()
            yield SourceFrame(
                self._undistort(capture.depth.astype(np.uint16, copy=False)),
                t_capture_ns=t_ns,
                timestamp_s=capture.depth_timestamp_usec / 1e6,
            )

    def close(self) -> None:
        self._device.stop()
