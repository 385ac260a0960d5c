"""Lens distortion of depth cameras: a distorted depth image resampled to a pinhole one.

The tracker assumes a pinhole camera (:class:`depthpose.camera.Intrinsics`).  A camera whose
lens distorts (the Azure Kinect's depth camera: 10 % 300 pixels from the centre) gives images
whose pixel ``(u, v)`` does not look along the pinhole ray of ``(u, v)``.
:class:`Undistorter` resamples each image onto the pinhole grid of the same ``fx, fy, cx,
cy``: every output pixel takes the depth of the input pixel its ray falls into (nearest
neighbour), so a depth is never blended across an edge (an average of a hand and the wall
behind it would be a point in mid-air).  A depth is the point's Z, which the resampling does
not change: the same ray, the same point.

The model is OpenCV's (Brown-Conrady radial and tangential, with the rational radial terms):
``(k1, k2, p1, p2[, k3[, k4, k5, k6]])`` in OpenCV's order, on normalised coordinates of
OpenCV's camera frame (x right, y down; the same pixel grid as ours).

References
----------
Brown, D. C., "Decentering distortion of lenses", Photogrammetric Engineering 32(3), 1966.
OpenCV, ``initUndistortRectifyMap`` and ``remap``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from depthpose.camera import Intrinsics


def camera_matrix(intrinsics: Intrinsics) -> np.ndarray:
    """(3, 3) float64 OpenCV camera matrix of ``intrinsics`` (the pixel grid is the same)."""
    return np.array(
        [[intrinsics.fx, 0.0, intrinsics.cx], [0.0, intrinsics.fy, intrinsics.cy], [0.0, 0.0, 1.0]], dtype=np.float64
    )


class Undistorter:
    """Resamples the distorted depth images of one camera onto its pinhole grid.

    Parameters
    ----------
    intrinsics : Intrinsics
        The camera's intrinsics (those of the distorted images, and of the output).
    coefficients : sequence of 4, 5 or 8 float
        OpenCV's ``k1, k2, p1, p2[, k3[, k4, k5, k6]]``.
    metric_radius : float, optional
        The normalised radius beyond which the model is not valid (the Azure Kinect's
        calibration gives one): output pixels farther out get no reading.
    """

    def __init__(self, intrinsics: Intrinsics, coefficients: ArrayLike, *, metric_radius: float | None = None) -> None:
        import cv2

        values = np.asarray(coefficients, dtype=np.float64).reshape(-1)
        if values.size not in (4, 5, 8) or not np.all(np.isfinite(values)):
            raise ValueError(
                f"`coefficients` must be 4, 5 or 8 finite numbers (k1, k2, p1, p2[, k3[, k4, k5, k6]]), "
                f"got {values.tolist()}"
            )
        self.intrinsics = intrinsics
        self.coefficients = values
        matrix = camera_matrix(intrinsics)
        size = (intrinsics.width, intrinsics.height)
        # For every output (pinhole) pixel, where its ray meets the distorted image.
        map_x, map_y = cv2.initUndistortRectifyMap(matrix, values, None, matrix, size, cv2.CV_32FC1)
        if metric_radius is not None and metric_radius > 0:
            u = np.arange(intrinsics.width, dtype=np.float64)
            v = np.arange(intrinsics.height, dtype=np.float64)[:, None]
            r2 = ((u - intrinsics.cx) / intrinsics.fx) ** 2 + ((v - intrinsics.cy) / intrinsics.fy) ** 2
            outside = r2 > metric_radius**2
            map_x[outside] = -1.0  # outside the input: the border value, no reading
            map_y[outside] = -1.0
        self._maps = (map_x, map_y)

    @property
    def is_identity(self) -> bool:
        """Whether the coefficients are all zero (the images are pinhole already)."""
        return not np.any(self.coefficients)

    def __call__(self, depth: np.ndarray) -> np.ndarray:
        """(H, W) uint16 distorted depth -> (H, W) uint16 pinhole depth (0 where nothing maps)."""
        import cv2

        if depth.shape != self.intrinsics.shape:
            raise ValueError(f"`depth` must be {self.intrinsics.shape}, got {depth.shape}")
        return cv2.remap(
            np.ascontiguousarray(depth),
            *self._maps,
            interpolation=cv2.INTER_NEAREST,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
