"""The body's silhouette: where the sensor saw the body, and the nearest body pixel of every
other pixel (the silhouette / free-space evidence of Wei et al. 2012 and Ganapathi et al. 2012).

A depth camera sees through every pixel off the body: a model surface that projects there
is in free space.  The local optimisation (:mod:`depthpose.tracker.localopt`) pulls such
surface back towards the silhouette; the lookup (:mod:`depthpose.tracker.lookup`) and the
vote count how far a pose's joints and vertices stray from it.  Beyond an image edge that
cuts the body (:func:`depthpose.tracker.localopt.cut_edges`) the sensor saw nothing, so a
point there is out of view, not in free space.

References
----------
X. Wei, P. Zhang, J. Chai, "Accurate Realtime Full-body Motion Capture Using a Single Depth
Camera", SIGGRAPH Asia 2012 (the 2-D silhouette term).
V. Ganapathi, C. Plagemann, D. Koller, S. Thrun, "Real-Time Human Pose Tracking from Range
Data", ECCV 2012 (the free-space constraint).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from depthpose._jit import njit
from depthpose.camera import Intrinsics

#: The preparation deletes the body's outermost ring of pixels (contour removal, paper Sect.
#: 2) and the far side of depth jumps; the silhouette gets them back by this many pixels.
SILHOUETTE_GROWTH_PX = 1
#: The image edges' width (pixels) within which a body reaching it counts as cut by it.
CUT_EDGE_PX = 3


#: The nearest-pixel map covers the body's bounding box grown by this many pixels; a point
#: projecting farther out is taken at the box's edge (its pull keeps its direction).
MAP_MARGIN_PX = 32


@dataclass(frozen=True, eq=False)
class Silhouette:
    """The silhouette of a prepared depth image and the nearest silhouette pixel of every pixel.

    Attributes
    ----------
    nearest : (h, w, 2) int32
        Per pixel of the map (the body's bounding box grown by :data:`MAP_MARGIN_PX`),
        (row, col) in the image of the nearest silhouette pixel (itself on the silhouette);
        (1, 1) of -1 when the image holds no body.
    frame : (8,) int64
        The map's origin (row, col) in the image, the image's (height, width), and whether
        the body reaches the top, bottom, left and right image edge (1 or 0): what the
        numba kernels take with ``nearest``.
    intrinsics : Intrinsics
    """

    nearest: np.ndarray
    frame: np.ndarray
    intrinsics: Intrinsics

    @classmethod
    def of(cls, depth_m: np.ndarray, intrinsics: Intrinsics) -> Silhouette:
        """The silhouette of a prepared depth image (metres, 0 off the body)."""
        depth_m = np.asarray(depth_m)
        if depth_m.shape != intrinsics.shape:
            raise ValueError(f"`depth_m` must be {intrinsics.shape} for its camera, got {depth_m.shape}")
        cut = cut_edges(depth_m)
        height, width = depth_m.shape
        rows = np.flatnonzero((depth_m > 0).any(axis=1))
        if not len(rows):
            frame = np.array([0, 0, height, width, *cut], dtype=np.int64)
            return cls(nearest=np.full((1, 1, 2), -1, dtype=np.int32), frame=frame, intrinsics=intrinsics)
        cols = np.flatnonzero((depth_m > 0).any(axis=0))
        m = MAP_MARGIN_PX + SILHOUETTE_GROWTH_PX
        r0, r1 = max(rows[0] - m, 0), min(rows[-1] + m + 1, height)
        c0, c1 = max(cols[0] - m, 0), min(cols[-1] + m + 1, width)
        body = (depth_m[r0:r1, c0:c1] > 0).astype(np.uint8)
        if SILHOUETTE_GROWTH_PX:
            size = 2 * SILHOUETTE_GROWTH_PX + 1
            body = np.asarray(cv2.dilate(body, np.ones((size, size), np.uint8)), dtype=np.uint8)
        _, labels = cv2.distanceTransformWithLabels(
            1 - body, cv2.DIST_L2, cv2.DIST_MASK_3, labelType=cv2.DIST_LABEL_PIXEL
        )
        nearest = np.empty((*body.shape, 2), dtype=np.int32)
        _nearest_pixels(body, labels, r0, c0, nearest)
        frame = np.array([r0, c0, height, width, *cut], dtype=np.int64)
        return cls(nearest=nearest, frame=frame, intrinsics=intrinsics)

    @property
    def cut(self) -> np.ndarray:
        """(4,) bool: whether the body reaches the top, bottom, left and right image edge."""
        return self.frame[4:].astype(bool)

    @property
    def camera(self) -> tuple[float, float, float, float]:
        c = self.intrinsics
        return float(c.fx), float(c.fy), float(c.cx), float(c.cy)

    def outside_m(self, points: np.ndarray) -> np.ndarray:
        """(n,) how far each point lies off the silhouette, metres at its own depth (0 on it,
        beyond an edge that cuts the body, or behind the camera).

        Parameters
        ----------
        points : (n, 3) float
            Camera-frame points.
        """
        points = np.ascontiguousarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"`points` must be (n, 3), got {points.shape}")
        out = np.empty(len(points))
        _outside_m(points, self.nearest, self.frame, *self.camera, out)
        return out


def nearest_surface(depth_m: np.ndarray, radius_px: int) -> np.ndarray:
    """(H, W) float32: per pixel, the nearest surface measured within ``radius_px`` pixels of it
    (the least reading > 0 in the ``2 radius_px + 1`` square about it; 0 where there is none).

    A model part a few pixels off the real one (an arm held in front of the chest) projects
    partly onto the surface behind the real part; against this map it is in free space only
    when it lies in front of everything seen about it (Ganapathi et al. 2012's constraint with
    that much slack)."""
    depth = np.asarray(depth_m, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f"`depth_m` must be (H, W), got {depth.shape}")
    if radius_px < 0:
        raise ValueError(f"`radius_px` must be >= 0, got {radius_px}")
    out = np.zeros(depth.shape, dtype=np.float32)
    seen = depth > 0
    rows, cols = np.flatnonzero(seen.any(axis=1)), np.flatnonzero(seen.any(axis=0))
    if not len(rows):
        return out
    # Only the readings' bounding box grown by the radius can be near a reading.
    r = int(radius_px)
    r0, r1 = max(rows[0] - r, 0), min(rows[-1] + r + 1, depth.shape[0])
    c0, c1 = max(cols[0] - r, 0), min(cols[-1] + r + 1, depth.shape[1])
    box = depth[r0:r1, c0:c1]
    far = np.where(box > 0, box, np.float32(np.inf))
    # Beyond the image nothing is seen (erode's default border would be the largest float).
    kernel = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    near = np.asarray(
        cv2.erode(far, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=float("inf")), dtype=np.float32
    )
    near[~np.isfinite(near)] = 0.0
    out[r0:r1, c0:c1] = near
    return out


def cut_edges(depth_m: np.ndarray) -> np.ndarray:
    """(4,) bool: whether the body in a prepared depth image (0 off the body) reaches within
    :data:`CUT_EDGE_PX` of its top, bottom, left and right edge (all False when empty)."""
    if depth_m.size == 0:
        return np.zeros(4, dtype=bool)
    k = CUT_EDGE_PX
    return np.array([depth_m[:k].any(), depth_m[-k:].any(), depth_m[:, :k].any(), depth_m[:, -k:].any()])


@njit(cache=True)
def _nearest_pixels(body, labels, row0, col0, nearest):
    """``nearest[r, c]`` = the image pixel (row, col) of the body pixel labelled
    ``labels[r, c]``: DIST_LABEL_PIXEL numbers the zero pixels of its input (the body) 1, 2,
    ... in row-major order."""
    height, width = body.shape
    rows = np.empty(height * width, dtype=np.int32)
    cols = np.empty(height * width, dtype=np.int32)
    n = 0
    for r in range(height):
        for c in range(width):
            if body[r, c]:
                rows[n] = row0 + r
                cols[n] = col0 + c
                n += 1
    for r in range(height):
        for c in range(width):
            label = labels[r, c] - 1
            nearest[r, c, 0] = rows[label]
            nearest[r, c, 1] = cols[label]


@njit(cache=True, inline="always")
def silhouette_target(x, y, z, nearest, frame, fx, fy, cx, cy):
    """Where a point off the silhouette should go: the ray through its nearest silhouette
    pixel at the point's own depth, as (tx, ty, tz, outside); ``outside`` False (and the
    point itself) when the point projects onto the silhouette, is behind the camera, or lies
    beyond an image edge that cuts the body.  ``nearest`` and ``frame`` as in
    :class:`Silhouette`."""
    if not z > 1e-6 or nearest[0, 0, 0] < 0:
        return x, y, z, False
    row0, col0, height, width = frame[0], frame[1], frame[2], frame[3]
    u = np.rint(cx - fx * x / z)
    v = np.rint(cy - fy * y / z)
    if (v < 0 and frame[4]) or (v >= height and frame[5]) or (u < 0 and frame[6]) or (u >= width and frame[7]):
        return x, y, z, False
    col = int(min(max(u - col0, 0.0), nearest.shape[1] - 1.0))
    row = int(min(max(v - row0, 0.0), nearest.shape[0] - 1.0))
    nr, nc = nearest[row, col, 0], nearest[row, col, 1]
    if nr == v and nc == u:
        return x, y, z, False
    return (cx - nc) / fx * z, (cy - nr) / fy * z, z, True


@njit(cache=True)
def _outside_m(points, nearest, frame, fx, fy, cx, cy, out):
    for i in range(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        tx, ty, tz, outside = silhouette_target(x, y, z, nearest, frame, fx, fy, cx, cy)
        out[i] = np.sqrt((x - tx) ** 2 + (y - ty) ** 2 + (z - tz) ** 2) if outside else 0.0
