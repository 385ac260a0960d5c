"""The actor's viewing direction and the normalised frame (paper Sect. 2, "normalisation").

A least-squares plane through the points within 0.5 m of the cloud's centroid (mostly the
torso) gives the body's front; its normal, projected on the horizontal plane and oriented
towards the camera, is the viewing direction.  The paper fits once; we then refit a few
times on the points within 5 cm of the plane, because the visible side of a turned torso
and hands held in front of the chest tilt a single fit towards the camera (a 15 cm deep box
turned by 45 degrees: 38 degrees from one fit, 42.5 after refitting; on the real Kinect
frame with both hands in front of the chest: 87 degrees, then 23).  The angle is smoothed
over time with a gain that trusts planar, roundish fits more.  The cloud is then turned about the vertical axis
through a pivot so that the actor faces the camera, which is how the pose database is
normalised; the paper handles turns of about +-45 degrees this way.

Angle convention
----------------
Camera frame as in :mod:`depthpose.camera` (+Y up, +Z forward, +X the camera's left).
``phi`` is the right-handed rotation about +Y that takes the direction ``(0, 0, -1)``
(facing the camera, against the optical axis) to the actor's viewing direction ``d``::

    d = (-sin(phi), 0, -cos(phi))        phi = atan2(-d_x, -d_z)

``phi = 0``: the actor's front is parallel to the image plane.  ``phi > 0``: the actor has
turned to their own left (counter-clockwise seen from above); their chest then points
towards the camera's right (-X).  Angles are in radians, wrapped to ``(-pi, pi]``.

The vertical axis is the camera's +Y: the camera is assumed level.

References
----------
M. Baak et al., "A Data-Driven Approach for Real-Time Full Body Pose Reconstruction from a
Depth Camera", ICCV 2011, Sect. 2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from depthpose._jit import njit


@dataclass(frozen=True, slots=True)
class ViewDirParams:
    """Parameters of the plane fit and of the smoothing, all in one place.

    With the standard deviations ``s0 <= s1 <= s2`` of the fitted points along the
    eigenvectors of their covariance (square roots of the eigenvalues, so the ratios are
    ratios of lengths):

    - planarity ``p = 1 - s0 / s1``: 1 for a flat plate, 0.53 for a hemisphere's visible
      surface, 0 for a blob with no thin direction;
    - circularity ``c = s1 / s2``: 1 when the two in-plane extents are equal, small for a
      strip (an actor seen from the side, or half occluded), whose normal is poorly defined;
    - weight ``w = clip((p - planarity_min) / (1 - planarity_min), 0, 1)
      * min(1, c / circularity_ref)``; the smoothing gain is ``gain * w``.
    """

    #: Points within this distance of the centroid take part in the fit (paper: 0.5 m).
    radius_m: float = 0.5
    #: Fewer points in the sphere than this: no fit.
    min_points: int = 30
    #: Refits on the points within ``inlier_m`` of the previous plane (0 = the paper's single
    #: fit).  The slab holds a frontal chest's relief (~3-5 cm) and drops side faces, arms
    #: and hands in front of the body.
    refine_iterations: int = 3
    inlier_m: float = 0.05
    #: Planarity at and below which a fit counts nothing.  A frontal torso (front surface
    #: only, ~3 cm of depth relief over a 40 cm wide chest) has p ~ 0.8.
    planarity_min: float = 0.5
    #: Circularity from which a fit counts fully.  A torso with the upper arms and thighs
    #: inside the 0.5 m sphere is about 0.45 m wide and 1 m high: c ~ 0.45.
    circularity_ref: float = 0.35
    #: A fit whose normal is this close to vertical gives no direction (|horizontal part| of
    #: the unit normal below this).
    min_horizontal: float = 0.3
    #: Smoothing gain of a fully trusted fit: ``phi += gain * w * (measured - phi)``.  At
    #: 30 fps, 0.5 follows a turn within a few frames and halves single-frame jitter.
    gain: float = 0.5

    def __post_init__(self) -> None:
        for name in ("radius_m", "inlier_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"`{name}` must be a positive number of metres, got {value!r}")
        if self.refine_iterations < 0:
            raise ValueError(f"`refine_iterations` must be >= 0, got {self.refine_iterations!r}")
        if self.min_points < 3:
            raise ValueError(f"`min_points` must be >= 3 (a plane), got {self.min_points!r}")
        for name in ("planarity_min", "min_horizontal"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"`{name}` must be in [0, 1), got {getattr(self, name)!r}")
        for name in ("circularity_ref", "gain"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"`{name}` must be in (0, 1], got {getattr(self, name)!r}")


@dataclass(frozen=True, slots=True)
class PlaneFit:
    """The plane fitted to one frame's torso points and the viewing direction it gives."""

    valid: bool  # False: too few points or a near-vertical normal; phi is NaN, weight 0
    phi: float  # radians, see the module docstring
    normal: np.ndarray  # (3,) float64 unit normal of the refined plane, oriented towards the camera
    centre: np.ndarray  # (3,) float64 mean of the refined plane's inliers
    eigenvalues: np.ndarray  # (3,) float64 ascending, covariance of all points in the sphere (m^2)
    n_points: int  # points inside the sphere
    n_inliers: int  # points of the last refit
    planarity: float  # of all points in the sphere (the paper's criterion)
    circularity: float
    weight: float  # in [0, 1], how much the smoother trusts this fit


def wrap_angle(angle):
    """Angle(s) in radians wrapped to ``(-pi, pi]``."""
    wrapped = np.pi - np.mod(np.pi - np.asarray(angle, dtype=np.float64), 2.0 * np.pi)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def angle_direction(phi: float) -> np.ndarray:
    """(3,) the horizontal unit viewing direction ``(-sin(phi), 0, -cos(phi))`` of ``phi``.

    (The direction a pose's joints face is :func:`depthpose.tracker.normalise.facing_direction`.)
    """
    return np.array([-math.sin(phi), 0.0, -math.cos(phi)])


def direction_angle(direction: np.ndarray) -> float:
    """``phi`` of a horizontal viewing direction ``d``: ``atan2(-d_x, -d_z)`` (the inverse of
    :func:`angle_direction`)."""
    return math.atan2(-direction[0], -direction[2])


def fit_view_direction(
    cloud: np.ndarray, centroid: np.ndarray | None = None, *, params: ViewDirParams = ViewDirParams()
) -> PlaneFit:
    """Least-squares plane of the torso and the viewing direction (paper Sect. 2).

    Parameters
    ----------
    cloud : (n, 3) float
        Camera-frame body points in metres (e.g. :attr:`PreparedFrame.cloud`).
    centroid : (3,) float or None
        Centre of the fitting sphere; default: the mean of ``cloud``.
    params : ViewDirParams

    Returns
    -------
    PlaneFit
        ``valid == False`` (never an exception) when the sphere holds fewer than
        ``params.min_points`` points or the normal is nearly vertical.
    """
    cloud = np.asarray(cloud)
    if cloud.ndim != 2 or cloud.shape[1] != 3:
        raise ValueError(f"`cloud` must be (n, 3), got {cloud.shape}")
    cloud = np.ascontiguousarray(cloud, dtype=np.float32)
    if centroid is None:
        centroid = cloud.mean(axis=0, dtype=np.float64) if len(cloud) else np.full(3, np.nan)
    centroid = np.asarray(centroid, dtype=np.float64).reshape(3)
    nan3 = np.full(3, np.nan)
    if not np.isfinite(centroid).all():
        return PlaneFit(False, math.nan, nan3, nan3, nan3, 0, 0, 0.0, 0.0, 0.0)
    used = np.zeros(len(cloud), dtype=np.bool_)
    n, _, centre, cov = _plane_moments(cloud, centroid, params.radius_m**2, centroid, nan3, np.inf, used)
    if n < params.min_points:
        return PlaneFit(False, math.nan, nan3, nan3, nan3, n, 0, 0.0, 0.0, 0.0)
    eigenvalues, normal = _plane(centre, cov)
    s0, s1, s2 = np.sqrt(eigenvalues)
    planarity = 1.0 - s0 / s1 if s1 > 0.0 else 0.0
    circularity = s1 / s2 if s2 > 0.0 else 0.0
    n_inliers = n
    for _ in range(params.refine_iterations):
        trial = used.copy()
        count, changed, trial_centre, trial_cov = _plane_moments(
            cloud, centroid, params.radius_m**2, centre, normal, params.inlier_m, trial
        )
        if count < params.min_points or not changed:
            break
        used, n_inliers, centre = trial, count, trial_centre
        _, normal = _plane(centre, trial_cov)
    horizontal = math.hypot(normal[0], normal[2])
    if horizontal < params.min_horizontal:
        return PlaneFit(False, math.nan, normal, centre, eigenvalues, n, n_inliers, planarity, circularity, 0.0)
    weight = min(max((planarity - params.planarity_min) / (1.0 - params.planarity_min), 0.0), 1.0) * min(
        circularity / params.circularity_ref, 1.0
    )
    phi = direction_angle(normal)
    return PlaneFit(True, phi, normal, centre, eigenvalues, n, n_inliers, planarity, circularity, weight)


def _plane(centre: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ascending eigenvalues of ``cov`` and the unit normal (eigenvector of the smallest),
    oriented towards the camera at the origin."""
    eigenvalues, eigenvectors = np.linalg.eigh(cov)
    normal = eigenvectors[:, 0]
    if normal @ centre > 0.0:
        normal = -normal
    return np.maximum(eigenvalues, 0.0), normal


@njit(cache=True)
def _plane_moments(cloud, centroid, radius_sq, origin, normal, slab, used):
    """Count, mean and covariance of the points within the sphere and the slab.

    A point counts when it lies within ``sqrt(radius_sq)`` of ``centroid`` and, for a finite
    ``slab``, within ``slab`` of the plane through ``origin`` with ``normal``.  ``used``
    (n,) bool is updated to the points that count; ``changed`` tells whether it moved.
    Sums run relative to the centroid, in float64.
    """
    count = 0
    changed = False
    s = np.zeros(3)
    ss = np.zeros((3, 3))
    d = np.empty(3)
    for i in range(cloud.shape[0]):
        r2 = 0.0
        for k in range(3):
            d[k] = np.float64(cloud[i, k]) - centroid[k]
            r2 += d[k] * d[k]
        ok = r2 <= radius_sq
        if ok and slab < np.inf:
            off = 0.0
            for k in range(3):
                off += (np.float64(cloud[i, k]) - origin[k]) * normal[k]
            ok = abs(off) <= slab
        if ok != used[i]:
            used[i] = ok
            changed = True
        if ok:
            count += 1
            for k in range(3):
                s[k] += d[k]
                for m in range(3):
                    ss[k, m] += d[k] * d[m]
    mean = s / max(count, 1)
    cov = ss / max(count, 1) - np.outer(mean, mean)
    return count, changed, mean + centroid, cov


class ViewDirectionSmoother:
    """Exponential smoothing of the viewing direction with an adaptive gain (paper Sect. 2).

    One per camera.  The first valid fit with a positive weight is taken as it is (a fit of
    weight 0, e.g. with both hands in front of the chest, carries no direction); after that
    ``phi <- wrap(phi + gain * w * wrap(measured - phi))`` with the fit's weight ``w``, so the
    average runs the short way round at +-pi.  Invalid fits leave ``phi`` unchanged.

    Examples
    --------
    >>> s = ViewDirectionSmoother()
    >>> s.phi is None
    True
    """

    def __init__(self, *, params: ViewDirParams = ViewDirParams()) -> None:
        self.params = params
        self._phi: float | None = None

    @property
    def phi(self) -> float | None:
        """The smoothed angle (radians), None before the first fit that counts."""
        return self._phi

    def reset(self) -> None:
        """Forget the history (the actor left, the camera moved)."""
        self._phi = None

    def update(self, fit: PlaneFit) -> float:
        """Folds one frame's fit in; returns the smoothed angle (0.0 before any fit that counts)."""
        if fit.valid and fit.weight > 0.0:
            if self._phi is None:
                self._phi = wrap_angle(fit.phi)
            else:
                step = self.params.gain * fit.weight * wrap_angle(fit.phi - self._phi)
                self._phi = wrap_angle(self._phi + step)
        return 0.0 if self._phi is None else self._phi


@dataclass(frozen=True, slots=True)
class NormalisingTransform:
    """Rotation about the vertical axis through ``pivot`` that turns the actor to face the camera.

    :meth:`apply` maps camera-frame points to the normalised frame, in which the viewing
    direction ``d(phi)`` becomes ``(0, 0, -1)``; :meth:`invert` maps back.  The pivot stays
    in place.
    """

    pivot: np.ndarray  # (3,) float64, camera-frame metres (e.g. the cloud's centroid)
    phi: float  # radians, the actor's viewing direction

    def __post_init__(self) -> None:
        pivot = np.asarray(self.pivot, dtype=np.float64).reshape(-1)
        if pivot.shape != (3,) or not np.isfinite(pivot).all():
            raise ValueError(f"`pivot` must be a finite (3,) point, got {self.pivot!r}")
        if not math.isfinite(self.phi):
            raise ValueError(f"`phi` must be finite, got {self.phi!r}")
        object.__setattr__(self, "pivot", pivot)

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) float64 ``R_y(-phi)``: camera-frame directions -> normalised frame."""
        c, s = math.cos(self.phi), math.sin(self.phi)
        return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) camera-frame points -> (..., 3) normalised-frame points (float64)."""
        points = _as_points(points)
        return (points - self.pivot) @ self.rotation.T + self.pivot

    def invert(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) normalised-frame points -> (..., 3) camera-frame points (float64)."""
        points = _as_points(points)
        return (points - self.pivot) @ self.rotation + self.pivot


def normalise_cloud(points: np.ndarray, pivot: np.ndarray, phi: float) -> np.ndarray:
    """(n, 3) camera-frame points turned so that the actor faces the camera (paper Sect. 2)."""
    return NormalisingTransform(pivot, phi).apply(points)


def _as_points(points) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.shape[-1:] != (3,):
        raise ValueError(f"`points` must be (..., 3), got {points.shape}")
    return points
