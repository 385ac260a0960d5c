"""Accuracy measures of the evaluation (paper Sect. 4), on arrays of per-frame results.

- :func:`error_summary`: mean joint error, per-joint error, the share of joint estimates
  within 10 cm, the worst frame;
- :func:`end_effector_visibility` and :func:`feature_check`: the paper's check of the
  geodesic extrema against the true end effectors, counting only frames where all five
  are visible;
- :func:`recovery_frames`: frames after an injected loss until the error is back under a
  threshold.

The voting split is :meth:`depthpose.tracker.evaluate.TrackRun.winner_shares`.
All lengths are metres unless a name ends in ``_mm``.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from depthpose.camera import Intrinsics
from depthpose.skeleton import END_EFFECTORS, JOINT_NAMES, N_JOINTS

#: The issue's accuracy threshold: "share of joints within 10 cm", recovery "back under 10 cm".
WITHIN_M = 0.10
#: The paper's feature check (Sect. 4): an extremum within 0.2 m of the end effector.
FEATURE_RADIUS_M = 0.20

#: Every assignment of the 5 extrema to the 5 end effectors, (120, 5).
_PERMUTATIONS = np.array(list(itertools.permutations(range(len(END_EFFECTORS)))), dtype=np.intp)


@dataclass(frozen=True, slots=True)
class ErrorSummary:
    """Joint errors of one tracker run over the frames counted.

    ``frames_without_pose`` frames (no person found) have no error: they are left out of
    the means and count as misses in ``within_share``.
    """

    frames: int  # frames counted
    frames_without_pose: int
    mean_mm: float  # mean over the joints of the frames with a pose; NaN if none
    median_frame_mm: float  # median over frames of the per-frame mean error
    per_joint_mm: tuple[float, ...]  # (20,) mean error of each joint, JOINT_NAMES order
    within_share: float  # share of the frames x 20 joint estimates within the threshold
    worst_frame: int  # frame index (of the whole run) of the largest mean error; -1 if none
    worst_frame_mm: float

    def to_dict(self) -> dict:
        return {
            "frames": self.frames,
            "frames_without_pose": self.frames_without_pose,
            "mean_mm": _json_float(self.mean_mm),
            "median_frame_mm": _json_float(self.median_frame_mm),
            "per_joint_mm": {n: _json_float(v) for n, v in zip(JOINT_NAMES, self.per_joint_mm)},
            "within_share": _json_float(self.within_share),
            "worst_frame": self.worst_frame,
            "worst_frame_mm": _json_float(self.worst_frame_mm),
        }


def error_summary(errors: np.ndarray, *, counted: np.ndarray | None = None, within_m: float = WITHIN_M) -> ErrorSummary:
    """Summary of per-joint errors (paper Sect. 4, Fig. 5).

    Parameters
    ----------
    errors : (T, 20) float
        Euclidean joint errors in metres (:func:`depthpose.tracker.evaluate.joint_errors`),
        NaN where the tracker gave no pose.
    counted : (T,) bool, optional
        The frames to count (default all), e.g. without an injected garbage frame.
    within_m : float
        Threshold of ``within_share``.

    Returns
    -------
    ErrorSummary
        Means in millimetres; ``worst_frame`` indexes ``errors``.

    Examples
    --------
    >>> e = np.full((2, 20), 0.05); e[1, 0] = 0.45              # one joint 45 cm off in frame 1
    >>> s = error_summary(e)
    >>> round(s.mean_mm, 1), s.within_share, s.worst_frame, round(s.worst_frame_mm, 1)
    (60.0, 0.975, 1, 70.0)
    """
    errors = np.asarray(errors, dtype=np.float64)
    if errors.ndim != 2 or errors.shape[1] != N_JOINTS:
        raise ValueError(f"`errors` must be (T, {N_JOINTS}) metres, got {errors.shape}")
    if counted is None:
        counted = np.ones(len(errors), dtype=bool)
    counted = np.asarray(counted)
    if counted.shape != (len(errors),) or counted.dtype != bool:
        raise ValueError(f"`counted` must be ({len(errors)},) bool, got {counted.shape} {counted.dtype}")
    if not (np.isfinite(within_m) and within_m > 0):
        raise ValueError(f"`within_m` must be > 0 metres, got {within_m!r}")
    rows = errors[counted]
    has_pose = ~np.all(np.isnan(rows), axis=1)
    posed = rows[has_pose]
    frame_mean = np.nanmean(posed, axis=1) if len(posed) else np.zeros(0)
    with np.errstate(invalid="ignore"):
        within = np.count_nonzero(rows < within_m) / rows.size if rows.size else float("nan")
    if len(posed):
        worst_posed = int(np.nanargmax(frame_mean))
        worst = int(np.flatnonzero(counted)[np.flatnonzero(has_pose)[worst_posed]])
        worst_mm = 1000.0 * float(frame_mean[worst_posed])
        per_joint = tuple(1000.0 * np.nanmean(posed, axis=0))
        mean, median = 1000.0 * float(np.nanmean(posed)), 1000.0 * float(np.median(frame_mean))
    else:
        worst, worst_mm = -1, float("nan")
        per_joint = (float("nan"),) * N_JOINTS
        mean = median = float("nan")
    return ErrorSummary(
        frames=len(rows),
        frames_without_pose=int(np.count_nonzero(~has_pose)),
        mean_mm=mean,
        median_frame_mm=median,
        per_joint_mm=tuple(float(v) for v in per_joint),
        within_share=float(within),
        worst_frame=worst,
        worst_frame_mm=worst_mm,
    )


@dataclass(frozen=True, slots=True)
class VisibilityParams:
    """When an end effector counts as visible in a depth frame (:func:`end_effector_visibility`).

    A joint lies inside its body part, so the surface the camera sees in front of it is
    nearer by about the part's radius: 2-3 cm for a hand, 4-5 cm for a foot, 9-10 cm for
    the head (the Head joint is the head's centre, 8 cm below its top).
    """

    #: The (2 w + 1)^2 pixels around the projected joint are looked at: a hand is 3-4 pixels
    #: wide at 3 m on the SR4000, so the joint's own pixel may have lost its reading at an edge.
    window_px: int = 1
    #: A reading more than this nearer than the joint is another surface hiding it (metres):
    #: above the head's radius plus the SR4000's noise at 4 m (1 cm) and its 0.5 cm bias.
    in_front_m: float = 0.15
    #: A reading more than this farther than the joint is what lies behind it (metres).
    behind_m: float = 0.10
    #: A reading is the body, not the background, when nearer than the background by more
    #: than this (metres); the tracker's own rule (:class:`~depthpose.tracker.preprocess.PrepParams`).
    background_m: float = 0.06

    def __post_init__(self) -> None:
        if int(self.window_px) != self.window_px or self.window_px < 0:
            raise ValueError(f"`window_px` must be an integer >= 0, got {self.window_px!r}")
        for name in ("in_front_m", "behind_m", "background_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"`{name}` must be > 0 metres, got {value!r}")


def end_effector_visibility(
    depth_mm: np.ndarray,
    background_mm: np.ndarray | None,
    intrinsics: Intrinsics,
    end_effectors: np.ndarray,
    *,
    params: VisibilityParams = VisibilityParams(),
) -> np.ndarray:
    """Whether each true end effector is visible in its frame (for the paper's feature check).

    An end effector is visible when it projects into the image in front of the camera and,
    within ``params.window_px`` pixels of its projection, some pixel holds a body reading
    (a reading, nearer than the background by more than ``params.background_m``) at the
    joint's depth: no more than ``params.in_front_m`` nearer (else another part hides it) and
    no more than ``params.behind_m`` farther (else the joint is off the silhouette).

    Parameters
    ----------
    depth_mm : (T, H, W) uint16
        The recorded frames, millimetres, 0 = no reading.
    background_mm : (H, W) uint16 or None
        The background frame; None: every reading is the body.
    intrinsics : Intrinsics
        The camera of ``depth_mm``.
    end_effectors : (T, k, 3) float
        True joint positions, camera frame, metres (k = 5: :data:`~depthpose.skeleton.END_EFFECTORS`).
    params : VisibilityParams

    Returns
    -------
    (T, k) bool
    """
    depth_mm = np.asarray(depth_mm)
    if depth_mm.ndim != 3 or depth_mm.dtype != np.uint16 or depth_mm.shape[1:] != intrinsics.shape:
        raise ValueError(
            f"`depth_mm` must be (T, {intrinsics.height}, {intrinsics.width}) uint16, "
            f"got {depth_mm.shape} {depth_mm.dtype}"
        )
    points = np.asarray(end_effectors, dtype=np.float64)
    if points.ndim != 3 or points.shape[0] != depth_mm.shape[0] or points.shape[2] != 3:
        raise ValueError(f"`end_effectors` must be ({depth_mm.shape[0]}, k, 3) metres, got {points.shape}")
    if background_mm is not None:
        background_mm = np.asarray(background_mm)
        if background_mm.dtype != np.uint16 or background_mm.shape != intrinsics.shape:
            raise ValueError(
                f"`background_mm` must be {intrinsics.shape} uint16, got {background_mm.shape} {background_mm.dtype}"
            )
    # Strategy: one gather per window offset over all frames and joints at once.
    z = points[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.rint(intrinsics.project(points))
    ahead = np.isfinite(uv).all(axis=-1) & (z > 0)
    u = np.where(ahead, uv[..., 0], -1e9)
    v = np.where(ahead, uv[..., 1], -1e9)
    frame = np.broadcast_to(np.arange(len(points))[:, None], z.shape)
    visible = np.zeros(z.shape, dtype=bool)
    w = int(params.window_px)
    for dv in range(-w, w + 1):
        for du in range(-w, w + 1):
            uu, vv = u + du, v + dv
            inside = ahead & (uu >= 0) & (uu < intrinsics.width) & (vv >= 0) & (vv < intrinsics.height)
            ui = np.where(inside, uu, 0).astype(np.intp)
            vi = np.where(inside, vv, 0).astype(np.intp)
            reading = depth_mm[frame, vi, ui].astype(np.float64) / 1000.0
            body = inside & (reading > 0)
            if background_mm is not None:
                back = background_mm[vi, ui].astype(np.float64) / 1000.0
                body &= (back == 0) | (reading < back - params.background_m)
            visible |= body & (reading >= z - params.in_front_m) & (reading <= z + params.behind_m)
    return visible


@dataclass(frozen=True, slots=True)
class FeatureCheck:
    """The paper's feature check (Sect. 4) over the frames with all five end effectors visible."""

    frames: int  # frames counted: all 5 end effectors visible
    hits: tuple[int, ...]  # (5,) per end effector: frames with some extremum within the radius
    all_five: int  # frames where the 5 extrema match the 5 end effectors one to one,
    #   each within the radius
    radius_m: float

    @property
    def shares(self) -> dict[str, float]:
        """Per end effector, the share of counted frames in which it was hit."""
        return {n: (h / self.frames if self.frames else float("nan")) for n, h in zip(END_EFFECTORS, self.hits)}

    @property
    def all_five_share(self) -> float:
        return self.all_five / self.frames if self.frames else float("nan")

    def to_dict(self) -> dict:
        return {
            "frames": self.frames,
            "radius_m": self.radius_m,
            "per_end_effector": {n: _json_float(s) for n, s in self.shares.items()},
            "all_five_share": _json_float(self.all_five_share),
        }


def feature_check(
    extrema: Sequence[np.ndarray], end_effectors: np.ndarray, visible: np.ndarray, *, radius_m: float = FEATURE_RADIUS_M
) -> FeatureCheck:
    """How often the first five geodesic extrema lie on the true end effectors (paper Sect. 4).

    The extrema carry no labels: an end effector is *hit* when some of the frame's five
    extrema lies within ``radius_m`` of it, and the frame passes as a whole (``all_five``)
    when the extrema can be matched one to one to the end effectors, each within
    ``radius_m``.  Only frames where all five end effectors are visible count.

    Parameters
    ----------
    extrema : sequence of (<=5, 3) float
        Per frame the first five geodesic extrema (fewer when the tracker found fewer, none
        without a person), camera frame, metres.
    end_effectors : (T, 5, 3) float
        The true end effectors, same frame, in the order of :data:`~depthpose.skeleton.END_EFFECTORS`.
    visible : (T, 5) bool
        :func:`end_effector_visibility`.
    radius_m : float

    Returns
    -------
    FeatureCheck
    """
    k = len(END_EFFECTORS)
    truth = np.asarray(end_effectors, dtype=np.float64)
    visible = np.asarray(visible)
    n = len(extrema)
    if truth.shape != (n, k, 3):
        raise ValueError(f"`end_effectors` must be ({n}, {k}, 3), got {truth.shape}")
    if visible.shape != (n, k) or visible.dtype != bool:
        raise ValueError(f"`visible` must be ({n}, {k}) bool, got {visible.shape} {visible.dtype}")
    if not (np.isfinite(radius_m) and radius_m > 0):
        raise ValueError(f"`radius_m` must be > 0 metres, got {radius_m!r}")
    found = np.full((n, k, 3), np.nan)
    for t, points in enumerate(extrema):
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)[:k]
        found[t, : len(points)] = points
    counted = visible.all(axis=1)
    found, truth = found[counted], truth[counted]
    with np.errstate(invalid="ignore"):
        # close[t, i, j]: end effector i within the radius of extremum j
        close = np.linalg.norm(truth[:, :, None, :] - found[:, None, :, :], axis=-1) <= radius_m
    hits = close.any(axis=2).sum(axis=0)
    matched = close[:, np.arange(k)[None, :], _PERMUTATIONS].all(axis=2).any(axis=1)
    return FeatureCheck(
        frames=int(counted.sum()),
        hits=tuple(int(h) for h in hits),
        all_five=int(matched.sum()),
        radius_m=float(radius_m),
    )


def recovery_frames(frame_errors: np.ndarray, *, start: int, threshold_m: float = WITHIN_M) -> int | None:
    """Frames from ``start`` until the mean joint error is under ``threshold_m``.

    Parameters
    ----------
    frame_errors : (T,) float
        Mean joint error per frame, metres; NaN (no pose) is not under any threshold.
    start : int
        The first frame after the loss.
    threshold_m : float

    Returns
    -------
    int or None
        0 when frame ``start`` itself is under the threshold; None when no frame from
        ``start`` on is.

    Examples
    --------
    >>> recovery_frames(np.array([0.05, 0.9, 0.3, 0.2, 0.08, 0.3]), start=2, threshold_m=0.1)
    2
    """
    frame_errors = np.asarray(frame_errors, dtype=np.float64)
    if frame_errors.ndim != 1:
        raise ValueError(f"`frame_errors` must be (T,) metres, got {frame_errors.shape}")
    if not 0 <= start < len(frame_errors):
        raise ValueError(f"`start` must be a frame index in [0, {len(frame_errors)}), got {start!r}")
    with np.errstate(invalid="ignore"):
        good = np.flatnonzero(frame_errors[start:] < threshold_m)
    return int(good[0]) if len(good) else None


def _json_float(value: float) -> float | None:
    """A float for standard JSON: NaN becomes None."""
    return None if not np.isfinite(value) else round(float(value), 4)
