"""The floor: its plane in the camera frame, and from it how the camera is tilted.

The paper's camera is level (Baak et al. 2011, Sect. 2: the viewing direction is a turn about
the vertical axis only); a camera on a shelf or a TV looks down 10-30 degrees, and the
vertical of the room is then not the camera's Y axis.  The floor tells it: the largest plane
in the empty scene (the background frame) whose normal is within ``max_tilt_deg`` of the
camera's up direction and which lies below the camera.  It is found by RANSAC (Fischler and
Bolles 1981) over a sample of the scene's points and refined by a least-squares fit to its
inliers.  Each hypothesis is the plane of three readings near each other in the image (within
a twentieth of its width), which all lie on the floor far more often than three drawn from the
whole frame when the floor is a narrow band of it; a plane through the corner of floor and wall
holds points of both only in a strip along the corner, and is not taken for the floor
(``min_extent_m``).

:class:`LevelView` undoes the tilt: the depth image as a level camera at the same place would
see it (a pure rotation of the camera: each pixel's ray turned, its depth the turned point's Z),
so that everything after it (the viewing direction about the vertical, the lookup's normalised
query, the lowest extrema as the feet, the body's root below the chest) sees an upright person,
as the paper's level camera does.  The tracker's results are turned back into the camera frame.

References
----------
M. A. Fischler, R. C. Bolles, "Random Sample Consensus: A Paradigm for Model Fitting with
Applications to Image Analysis and Automated Cartography", Comm. ACM 24(6), 1981.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from depthpose.camera import Intrinsics


@dataclass(frozen=True)
class Floor:
    """The floor plane ``normal . x + height_m = 0`` in the camera frame (metres).

    Attributes
    ----------
    normal : (3,) float64
        Unit normal pointing up, out of the floor towards the camera's side.
    height_m : float
        The camera's height above the floor.
    inliers : int
        The sampled points within the inlier distance of the plane.
    """

    normal: np.ndarray
    height_m: float
    inliers: int

    @property
    def pitch_deg(self) -> float:
        """How far the camera looks down (degrees; negative: up): the floor's normal leans
        towards the camera (-Z) by as much."""
        return math.degrees(math.atan2(-self.normal[2], self.normal[1]))

    @property
    def roll_deg(self) -> float:
        """How far the camera is rolled about its optical axis (degrees; positive: the floor's
        normal leans towards the camera's +X)."""
        return math.degrees(math.atan2(self.normal[0], self.normal[1]))

    def distance_m(self, points: np.ndarray) -> np.ndarray:
        """(n,) signed height of camera-frame ``points`` (n, 3) above the floor."""
        return np.asarray(points, dtype=np.float64) @ self.normal + self.height_m


def estimate_floor(
    depth_mm: np.ndarray,
    intrinsics: Intrinsics,
    *,
    max_tilt_deg: float = 45.0,
    inlier_m: float = 0.03,
    min_share: float = 0.03,
    min_extent_m: float = 0.10,
    samples: int = 4000,
    iterations: int = 300,
    seed: int = 0,
) -> Floor:
    """The floor of a depth frame, best the empty scene (the module docstring).

    Parameters
    ----------
    depth_mm : (H, W) uint16
        Millimetres, 0 = no reading; ``(H, W) == intrinsics.shape``.
    intrinsics : Intrinsics
    max_tilt_deg : float
        The floor's normal lies within this of the camera's +Y (a camera pitched or rolled
        by less); a wall facing the camera does not.
    inlier_m : float
        A point within this of a plane is on it.
    min_share : float
        The floor must hold at least this share of the sampled points ...
    min_extent_m : float
        ... spread across it at least this much (the standard deviation of its points along
        its shorter axis in the plane), metres.
    samples, iterations, seed : int
        The points drawn from the frame, the RANSAC hypotheses, the random seed.

    Raises
    ------
    ValueError
        A frame of the wrong shape or type, or no floor in view (too little of it).
    """
    depth_mm = np.asarray(depth_mm)
    if depth_mm.shape != intrinsics.shape or depth_mm.dtype != np.uint16:
        raise ValueError(
            f"`depth_mm` must be {intrinsics.shape} uint16 millimetres, got {depth_mm.shape} {depth_mm.dtype}"
        )
    rng = np.random.default_rng(seed)
    rows, cols = np.nonzero(depth_mm)
    if len(rows) > samples:
        pick = rng.choice(len(rows), samples, replace=False)
        rows, cols = rows[pick], cols[pick]
    z = depth_mm[rows, cols].astype(np.float64) / 1000.0
    points = np.stack([(intrinsics.cx - cols) / intrinsics.fx * z, (intrinsics.cy - rows) / intrinsics.fy * z, z], 1)
    needed = max(3, int(math.ceil(min_share * len(points))))
    if len(points) < needed:
        raise ValueError(f"no floor in view: {len(points)} readings in the frame")
    cos_tilt = math.cos(math.radians(max_tilt_deg))
    height_px, width_px = depth_mm.shape
    valid = np.flatnonzero(depth_mm.ravel())
    reach = max(2, width_px // 20)
    best_count, best = 0, None
    for _ in range(iterations):
        r0, c0 = divmod(int(valid[rng.integers(len(valid))]), width_px)
        r = np.clip(r0 + np.concatenate([[0], rng.integers(-reach, reach + 1, 2)]), 0, height_px - 1)
        c = np.clip(c0 + np.concatenate([[0], rng.integers(-reach, reach + 1, 2)]), 0, width_px - 1)
        d = depth_mm[r, c].astype(np.float64) / 1000.0
        if not d.all():
            continue
        a, b, e = np.stack([(intrinsics.cx - c) / intrinsics.fx * d, (intrinsics.cy - r) / intrinsics.fy * d, d], 1)
        normal = np.cross(b - a, e - a)
        length = np.linalg.norm(normal)
        if length < 1e-9:
            continue
        normal /= length
        if normal[1] < 0:
            normal = -normal  # up: the camera's side
        height = -float(normal @ a)
        if normal[1] < cos_tilt or height <= 0:
            continue  # a wall, or a plane above the camera
        on = np.abs(points @ normal + height) < inlier_m
        count = int(np.count_nonzero(on))
        if count > best_count and _in_plane_extent(points[on]) >= min_extent_m:
            best_count, best = count, (normal, height)
    if best is None or best_count < needed:
        raise ValueError(
            f"no floor in view: no plane within {max_tilt_deg:g} degrees of level holds {100 * min_share:g} % of "
            "the readings (point the camera so that the floor in front of the person is seen)"
        )
    normal, height = best
    for band in (inlier_m, inlier_m / 2):  # least squares on the inliers, then on the nearer half
        near = points[np.abs(points @ normal + height) < band]
        centre = near.mean(axis=0)
        normal = np.linalg.svd(near - centre, full_matrices=False)[2][2]
        normal = normal if normal[1] >= 0 else -normal
        height = -float(normal @ centre)
    count = int(np.count_nonzero(np.abs(points @ normal + height) < inlier_m))
    return Floor(normal=normal, height_m=height, inliers=count)


def _in_plane_extent(points: np.ndarray) -> float:
    """The standard deviation of ``points`` (n, 3) along their second principal axis (metres):
    how wide a plane's inliers spread across it (a strip along a line: about 0)."""
    if len(points) < 3:
        return 0.0
    return float(np.linalg.svd(points - points.mean(axis=0), compute_uv=False)[1] / math.sqrt(len(points)))


@dataclass(frozen=True, eq=False)
class LevelView:
    """A level camera at the real camera's place, and the warp of depth images into it.

    The level frame has Y along the floor's normal (up) and Z along the camera's optical axis
    projected onto the floor (no turn about the vertical); its virtual camera keeps the real
    one's focal lengths, with the principal point and size that hold every pixel of the real
    image (a camera looking down 20 degrees: the level image is about a third taller).

    Attributes
    ----------
    to_level : (3, 3) float64
        Rotation of camera-frame points into the level frame (``p_level = to_level @ p``).
    camera : Intrinsics
        The real camera.
    intrinsics : Intrinsics
        The level camera's.
    """

    to_level: np.ndarray
    camera: Intrinsics
    intrinsics: Intrinsics
    _map_u: np.ndarray  # (H', W') float32: the real image's column each level pixel looks at
    _map_v: np.ndarray  # (H', W') float32: ... and row
    _scale: np.ndarray  # (H', W') float32: level depth / real depth along the pixel's ray

    @classmethod
    def of(cls, floor: Floor, camera: Intrinsics) -> LevelView:
        """The level view of a camera that sees ``floor``."""
        return cls.turned(level_rotation(floor.normal), camera)

    @classmethod
    def turned(cls, to_level: np.ndarray, camera: Intrinsics) -> LevelView:
        """The view of ``camera`` turned by ``to_level`` (camera frame -> level frame)."""
        to_level = np.asarray(to_level, dtype=np.float64)
        # The real image's border, turned: where it lands fixes the level image's extent.
        u = np.concatenate(
            [
                np.arange(camera.width),
                np.arange(camera.width),
                np.zeros(camera.height),
                np.full(camera.height, camera.width - 1.0),
            ]
        )
        v = np.concatenate(
            [
                np.zeros(camera.width),
                np.full(camera.width, camera.height - 1.0),
                np.arange(camera.height),
                np.arange(camera.height),
            ]
        )
        rays = _rays(camera, u, v) @ to_level.T
        if (rays[:, 2] <= 0.05).any():
            raise ValueError("the camera is tilted so far that part of its view points behind a level camera")
        a = -camera.fx * rays[:, 0] / rays[:, 2]  # u' - cx'
        b = -camera.fy * rays[:, 1] / rays[:, 2]  # v' - cy'
        # The principal point stays in the image (0 in both ranges), as every camera's does.
        cx, cy = -math.floor(min(a.min(), 0.0)), -math.floor(min(b.min(), 0.0))
        level = Intrinsics(
            fx=camera.fx,
            fy=camera.fy,
            cx=float(cx),
            cy=float(cy),
            width=int(math.ceil(max(a.max(), 0.0))) + cx + 1,
            height=int(math.ceil(max(b.max(), 0.0))) + cy + 1,
        )
        uu, vv = np.meshgrid(np.arange(level.width, dtype=np.float64), np.arange(level.height, dtype=np.float64))
        back = _rays(level, uu.ravel(), vv.ravel()) @ to_level  # level rays in the camera frame
        with np.errstate(divide="ignore", invalid="ignore"):
            ahead = back[:, 2] > 1e-6
            z = np.where(ahead, back[:, 2], 1.0)
            map_u = np.where(ahead, camera.cx - camera.fx * back[:, 0] / z, -1.0)
            map_v = np.where(ahead, camera.cy - camera.fy * back[:, 1] / z, -1.0)
        shape = (level.height, level.width)
        return cls(
            to_level=to_level,
            camera=camera,
            intrinsics=level,
            _map_u=map_u.reshape(shape).astype(np.float32),
            _map_v=map_v.reshape(shape).astype(np.float32),
            _scale=(1.0 / z).reshape(shape).astype(np.float32),  # a level ray (Z 1) is Z = back_z in the camera's
        )

    def footprint(self, block: int = 1) -> np.ndarray:
        """(H' // block, W' // block) bool: the level pixels the real camera sees (at a working
        resolution of ``block`` x ``block`` blocks: every pixel of the block seen)."""
        cam = self.camera
        seen = (
            (self._map_u > -0.5)
            & (self._map_u < cam.width - 0.5)
            & (self._map_v > -0.5)
            & (self._map_v < cam.height - 0.5)
        )
        h, w = seen.shape[0] // block, seen.shape[1] // block
        return np.asarray(seen[: h * block, : w * block].reshape(h, block, w, block).all(axis=(1, 3)))

    @property
    def to_camera(self) -> np.ndarray:
        """(3, 3) rotation of level-frame points into the camera frame."""
        return self.to_level.T

    @property
    def tilt_deg(self) -> float:
        """The angle between the camera's and the level frame's Y axes (pitch and roll together)."""
        return math.degrees(math.acos(float(np.clip(self.to_level[1, 1], -1.0, 1.0))))

    def warp(self, depth_mm: np.ndarray) -> np.ndarray:
        """(H', W') uint16 millimetres: ``depth_mm`` of the real camera as the level camera sees it
        (the nearest real pixel along each level ray; 0 where the real camera saw nothing)."""
        depth_mm = np.asarray(depth_mm)
        if depth_mm.shape != self.camera.shape or depth_mm.dtype != np.uint16:
            raise ValueError(
                f"`depth_mm` must be {self.camera.shape} uint16 millimetres, got {depth_mm.shape} {depth_mm.dtype}"
            )
        seen = cv2.remap(
            depth_mm, self._map_u, self._map_v, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )
        return np.minimum(np.rint(seen * self._scale), 65535).astype(np.uint16)


def level_rotation(normal: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of camera-frame points into the level frame of a floor with ``normal``
    (camera frame, up): Y along the normal, Z the optical axis projected onto the floor."""
    y = np.asarray(normal, dtype=np.float64)
    y = y / np.linalg.norm(y)
    z = np.array([0.0, 0.0, 1.0]) - y[2] * y
    z /= np.linalg.norm(z)
    return np.stack([np.cross(y, z), y, z])


def _rays(camera: Intrinsics, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n, 3) the rays (Z 1) of pixels ``(u, v)``, in the camera's frame."""
    return np.stack([(camera.cx - u) / camera.fx, (camera.cy - v) / camera.fy, np.ones_like(u, dtype=np.float64)], 1)
