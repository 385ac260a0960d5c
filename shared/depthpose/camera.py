"""Pinhole depth cameras, their presets, and the camera coordinate frame.

The camera frame follows the Kinect SDK: origin at the sensor, +Y up, +Z along
the viewing direction, right-handed, so +X points to the camera's left.  Image
column ``u`` grows to the right and row ``v`` grows downwards, hence::

    u = cx - fx * X / Z        v = cy - fy * Y / Z

All distances are metres; depth images are uint16 millimetres with 0 = no reading.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Pinhole intrinsics of a depth image (pixels)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"`{name}` must be finite, got {value!r}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of the images this camera produces."""
        return (self.height, self.width)

    def as_array(self) -> np.ndarray:
        """(4,) float64 ``[fx, fy, cx, cy]``, the recording-file form."""
        return np.array([self.fx, self.fy, self.cx, self.cy], dtype=np.float64)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_array(cls, values: ArrayLike, width: int, height: int) -> Intrinsics:
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if values.shape != (4,):
            raise ValueError(f"`intrinsics` must hold 4 values (fx, fy, cx, cy), got {values.shape}")
        return cls(float(values[0]), float(values[1]), float(values[2]), float(values[3]), int(width), int(height))

    def scaled(self, factor: float) -> Intrinsics:
        """The same camera at another resolution (``factor`` 0.5 halves it)."""
        return Intrinsics(
            self.fx * factor,
            self.fy * factor,
            (self.cx + 0.5) * factor - 0.5,
            (self.cy + 0.5) * factor - 0.5,
            int(round(self.width * factor)),
            int(round(self.height * factor)),
        )

    def project(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) camera-frame points -> (..., 2) pixel coordinates (u, v)."""
        points = np.asarray(points, dtype=np.float64)
        z = points[..., 2]
        u = self.cx - self.fx * points[..., 0] / z
        v = self.cy - self.fy * points[..., 1] / z
        return np.stack([u, v], axis=-1)

    def backproject(self, depth_m: np.ndarray) -> np.ndarray:
        """(H, W) depth in metres -> (H, W, 3) float32 camera-frame points."""
        depth_m = np.asarray(depth_m, dtype=np.float32)
        if depth_m.shape != self.shape:
            raise ValueError(f"`depth` must be {self.shape}, got {depth_m.shape}")
        u = np.arange(self.width, dtype=np.float32)
        v = np.arange(self.height, dtype=np.float32)[:, None]
        x = (np.float32(self.cx) - u) / np.float32(self.fx) * depth_m
        y = (np.float32(self.cy) - v) / np.float32(self.fy) * depth_m
        return np.stack([x, y, depth_m], axis=-1)


#: SwissRanger SR4000 (the paper's camera): 176x144 square pixels, 43.6 degrees
#: horizontal field of view (fx = fy = 220 px).
SR4000 = Intrinsics(220.0, 220.0, 87.5, 71.5, 176, 144)
#: Kinect v1 depth camera, N. Burrus's widely used calibration at 640x480.
KINECT = Intrinsics(594.2, 591.0, 339.3, 242.7, 640, 480)
#: Kinect v1 at half resolution (320x240).
KINECT_HALF = KINECT.scaled(0.5)

CAMERA_PRESETS: dict[str, Intrinsics] = {"sr4000": SR4000, "kinect": KINECT, "kinect-half": KINECT_HALF}


def camera_preset(name: str) -> Intrinsics:
    """The intrinsics of a named camera preset (``sr4000``, ``kinect``, ``kinect-half``)."""
    try:
        return CAMERA_PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown camera {name!r}; choose one of {', '.join(CAMERA_PRESETS)}") from None
