"""The static scene around the actor, and simple closed meshes for tests and benchmarks.

The paper subtracts a static, pre-recorded background (Baak et al. 2011, Sect. 2); the
simulator's background is a room corner: a floor plane below the camera and a back wall
facing it, rendered analytically per pixel (ray-plane), seen by a level camera or one looking
down (``pitch_deg``, a camera on a shelf or a TV) and rolled (``roll_deg``).  The actor is
composed with it by taking the nearer surface per pixel (:meth:`Scene.compose`).

Field of view and placement: with the camera 1.0 m above the floor, a 1.8 m actor is
entirely in view of the SR4000 (vertical half-angle 18 degrees) from about 3.0 m
(feet: ``fy * 1.0 / Z <= 72.5`` rows), and of the Kinect from about 2.5 m.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from depthpose.camera import Intrinsics
from depthpose.geometry import camera_tilt


@dataclass(frozen=True, slots=True)
class Scene:
    """Floor and back wall in the level frame: the camera's frame turned level.

    The level frame has its origin at the camera, Y up (against gravity) and Z forward along
    the floor; the camera frame is the level frame turned about X by the pitch, then about Z
    by the roll (:attr:`level_to_camera`).  With neither the two are the same.

    Attributes
    ----------
    floor_y : float
        Level-frame Y of the floor plane, metres (negative: the camera is ``-floor_y``
        above the floor).  Default: the camera at 1.0 m, about the hip height of an adult,
        so that the whole body fits the vertical field of view.
    wall_z : float
        Level-frame Z of the back wall (a vertical plane facing the camera), metres; ``inf``
        for no wall.  Default 4.5 m: a living-room depth, inside the SR4000's 5 m
        non-ambiguity range and the Kinect's useful range.
    pitch_deg : float
        How far the camera looks down, degrees (0: level; a camera on a shelf 10-30).
    roll_deg : float
        How far the camera is rolled about its optical axis, degrees (positive: turned
        clockwise as seen from behind it, the floor's far edge rising to the right of the
        image; the floor's normal leans towards the camera's +X).
    """

    floor_y: float = -1.0
    wall_z: float = 4.5
    pitch_deg: float = 0.0
    roll_deg: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.floor_y) and self.floor_y < 0):
            raise ValueError(f"`floor_y` must be negative (floor below the camera), got {self.floor_y!r}")
        if not self.wall_z > 0:
            raise ValueError(f"`wall_z` must be positive or inf, got {self.wall_z!r}")
        if not (math.isfinite(self.pitch_deg) and -60.0 <= self.pitch_deg <= 60.0):
            raise ValueError(f"`pitch_deg` must be within [-60, 60] degrees, got {self.pitch_deg!r}")
        if not (math.isfinite(self.roll_deg) and -45.0 <= self.roll_deg <= 45.0):
            raise ValueError(f"`roll_deg` must be within [-45, 45] degrees, got {self.roll_deg!r}")

    @property
    def level_to_camera(self) -> np.ndarray:
        """(3, 3) the rotation taking level-frame points into the camera frame (about X by
        ``-pitch_deg``: a point ahead on the level axis appears above the image centre; then
        about Z by ``-roll_deg``)."""
        return camera_tilt(self.pitch_deg, self.roll_deg)

    def background_depth(self, intrinsics: Intrinsics) -> np.ndarray:
        """(H, W) float32 depth of the empty scene, metres (read-only, cached per camera).

        Each pixel's ray ``Z * ((cx - u) / fx, (cy - v) / fy, 1)``, turned into the level
        frame, meets the floor (``Y = floor_y``) where it points downwards and the wall
        (``Z = wall_z``) where it points forwards; the nearer hit is the depth (the ray's
        camera Z is 1 per unit length), ``inf`` if neither.
        """
        return _background_depth(self, intrinsics)

    def compose(
        self, actor_depth_m: np.ndarray, intrinsics: Intrinsics, *, out: np.ndarray | None = None
    ) -> np.ndarray:
        """The actor in the scene: the per-pixel minimum of actor and background depth.

        Parameters
        ----------
        actor_depth_m : (H, W) float32
            The actor alone (``inf`` where absent), e.g. from
            :func:`depthpose.sim.render.render_depth`.
        intrinsics : Intrinsics
            The camera that rendered it.
        out : (H, W) float32, optional
            Where to write the result (may be ``actor_depth_m`` itself).

        Returns
        -------
        (H, W) float32
            Depth in metres, ``inf`` where neither actor nor scene is hit.
        """
        background = self.background_depth(intrinsics)
        if actor_depth_m.shape != background.shape:
            raise ValueError(f"`actor_depth_m` must be {background.shape} for this camera, got {actor_depth_m.shape}")
        return np.minimum(actor_depth_m, background, out=out, dtype=np.float32)


@functools.lru_cache(maxsize=16)
def _background_depth(scene: Scene, intrinsics: Intrinsics) -> np.ndarray:
    u = np.arange(intrinsics.width, dtype=np.float64)[None, :]
    v = np.arange(intrinsics.height, dtype=np.float64)[:, None]
    rays = np.stack(
        np.broadcast_arrays((intrinsics.cx - u) / intrinsics.fx, (intrinsics.cy - v) / intrinsics.fy, 1.0), -1
    )
    level = rays @ scene.level_to_camera  # R^T r per pixel: the rays in the level frame
    with np.errstate(divide="ignore", invalid="ignore"):
        floor = np.where(level[..., 1] < 0, scene.floor_y / level[..., 1], np.inf)
        wall = np.where(level[..., 2] > 0, scene.wall_z / level[..., 2], np.inf)
    depth = np.minimum(floor, wall).astype(np.float32)
    depth.setflags(write=False)
    return depth


def ellipsoid_mesh(center, radii, *, rings: int = 12, segments: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """A closed UV-sphere mesh of an axis-aligned ellipsoid.

    Parameters
    ----------
    center : (3,) float
        Centre, metres.
    radii : (3,) float
        Semi-axes along X, Y, Z, metres.
    rings, segments : int
        Latitude bands (>= 2) and longitude segments (>= 3).

    Returns
    -------
    vertices : (segments * (rings - 1) + 2, 3) float64
    faces : (2 * segments * (rings - 1), 3) int32
        Counter-clockwise seen from outside.
    """
    if rings < 2 or segments < 3:
        raise ValueError(f"need rings >= 2 and segments >= 3, got {rings}, {segments}")
    center = np.asarray(center, dtype=np.float64).reshape(3)
    radii = np.asarray(radii, dtype=np.float64).reshape(3)
    theta = np.pi * np.arange(1, rings) / rings  # polar angle of the inner rings
    phi = 2.0 * np.pi * np.arange(segments) / segments
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring_points = np.stack([st * np.cos(phi), ct * np.ones_like(phi), st * np.sin(phi)], axis=-1)
    unit = np.concatenate([[[0.0, 1.0, 0.0]], ring_points.reshape(-1, 3), [[0.0, -1.0, 0.0]]])
    vertices = center + radii * unit
    top, bottom = 0, len(unit) - 1

    def ring(r: int, s: int) -> int:  # vertex index of segment s on inner ring r
        return 1 + r * segments + s % segments

    faces = []
    for s in range(segments):
        faces.append((top, ring(0, s + 1), ring(0, s)))
        faces.append((bottom, ring(rings - 2, s), ring(rings - 2, s + 1)))
        for r in range(rings - 2):
            a, b = ring(r, s), ring(r, s + 1)
            c, d = ring(r + 1, s), ring(r + 1, s + 1)
            faces.append((a, b, d))
            faces.append((a, d, c))
    return vertices, np.array(faces, dtype=np.int32)


def box_mesh(center, size) -> tuple[np.ndarray, np.ndarray]:
    """A closed axis-aligned box: (8, 3) float64 vertices and (12, 3) int32 faces."""
    center = np.asarray(center, dtype=np.float64).reshape(3)
    half = 0.5 * np.asarray(size, dtype=np.float64).reshape(3)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    faces = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],  # -X, +X
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],  # -Y, +Y
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ],  # -Z, +Z
        dtype=np.int32,
    )
    return center + half * corners, faces


def merge_meshes(meshes) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate ``(vertices, faces)`` pairs into one mesh (faces re-indexed)."""
    all_vertices, all_faces, offset = [], [], 0
    for vertices, faces in meshes:
        all_vertices.append(np.asarray(vertices, dtype=np.float64))
        all_faces.append(np.asarray(faces, dtype=np.int64) + offset)
        offset += len(vertices)
    return np.concatenate(all_vertices), np.concatenate(all_faces).astype(np.int32)


def stand_in_body(
    *, distance_m: float = 2.5, floor_y: float = -1.0, height_m: float = 1.75
) -> tuple[np.ndarray, np.ndarray]:
    """A closed mesh of a standing person made of 7 ellipsoids (1,554 vertices, 3,080 faces).

    A stand-in of the size of the skinned body mesh, for rendering tests and
    benchmarks that must not depend on the body model: head, torso, pelvis, two arms
    held slightly away from the body and two legs, facing the camera.

    Parameters
    ----------
    distance_m : float
        Camera Z of the body's vertical axis, metres.
    floor_y : float
        Camera-frame Y of the floor the feet stand on, metres.
    height_m : float
        Standing height, metres; the proportions scale with it.
    """
    s = height_m / 1.75
    parts = [  # (centre x, y above floor, radii), metres for a 1.75 m person
        ((0.0, 1.62, 0.0), (0.10, 0.12, 0.11)),  # head
        ((0.0, 1.25, 0.0), (0.18, 0.25, 0.11)),  # torso
        ((0.0, 0.95, 0.0), (0.17, 0.12, 0.10)),  # pelvis
        ((0.30, 1.12, 0.0), (0.05, 0.33, 0.05)),  # arms
        ((-0.30, 1.12, 0.0), (0.05, 0.33, 0.05)),
        ((0.10, 0.45, 0.0), (0.08, 0.45, 0.08)),  # legs
        ((-0.10, 0.45, 0.0), (0.08, 0.45, 0.08)),
    ]
    meshes = [ellipsoid_mesh((s * x, floor_y + s * y, distance_m + s * z), s * np.asarray(r)) for (x, y, z), r in parts]
    return merge_meshes(meshes)
