"""``depthpose bench smoothing``: what the One Euro filter (:mod:`depthpose.smoothing`) does to the
tracker's poses: jitter of a still actor, added lag on a moving one, error against the truth.

Both recordings are simulated (:func:`depthpose.sim.simulate.simulate_clip`, the sensor's own
noise model) and tracked frame by frame by the hybrid tracker, as ``depthpose track`` does:

- **still**: one frame of a clip held for ``frames`` frames; *jitter* is the mean frame-to-frame
  motion of a joint (mm per frame), raw and filtered, after ``warmup`` frames (the tracker's first
  frames personalise the body, the filter's first frames settle);
- **moving**: the clip itself; *lag* per joint is the time shift (ms, 1 ms steps, the raw track
  linearly interpolated) that best lays the raw track onto the filtered one (least mean squared
  distance); the figure quoted is its mean over the joints weighted by each joint's mean speed
  (a joint that hardly moves has no measurable lag), and the hands' and wrists' apart;
- **ramps**: a point moving at a constant speed from rest (0.25-2 m/s): the filter's own lag
  after it has settled, without the tracker.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from depthpose.camera import camera_preset
from depthpose.motion.files import load_motion
from depthpose.sim.sensor import sensor_preset
from depthpose.sim.simulate import simulate_clip
from depthpose.skeleton import JOINT_NAMES
from depthpose.smoothing import OneEuroFilter, OneEuroSettings
from depthpose.tracker.tracker import Tracker

FPS = 30.0
#: The clip (a held-out one: not in the default database) and the frame held for the still actor.
CLIP = "02_05"
STILL_FRAME_S = 0.0
#: The joints whose lag is quoted apart: those that move the most in interaction.
HANDS = ("HandLeft", "HandRight", "WristLeft", "WristRight")
#: The shifts tried when measuring lag (ms).
MAX_LAG_MS = 200
RAMP_SPEEDS = (0.25, 0.5, 1.0, 2.0)  # m/s


def track_clip(recording, tracker: Tracker, progress: Callable[[int], None] | None = None) -> np.ndarray:
    """(T, 20, 3) float64: the tracker's joints per frame of ``recording`` (NaN: no person)."""
    joints = np.full((len(recording.depth), len(JOINT_NAMES), 3), np.nan)
    tracker.reset()
    for t, depth in enumerate(recording.depth):
        estimate = tracker.track(depth, recording.intrinsics, recording.background)
        joints[t] = estimate.joints
        if progress is not None:
            progress(1)
    return joints


def filtered(joints: np.ndarray, times: np.ndarray, settings: OneEuroSettings) -> np.ndarray:
    """``joints`` ((T, n, 3)) through a fresh One Euro filter at ``times`` (seconds)."""
    f = OneEuroFilter(settings)
    return np.stack([f(joints[k], float(times[k])) for k in range(len(joints))])


def jitter_mm(joints: np.ndarray) -> float:
    """Mean frame-to-frame motion of a joint, mm per frame (frames and joints with a position)."""
    steps = np.linalg.norm(np.diff(joints, axis=0), axis=2)
    return float(np.nanmean(steps) * 1e3)


def lag_ms(raw: np.ndarray, smooth: np.ndarray, fps: float, *, max_lag_ms: int = MAX_LAG_MS) -> float:
    """The shift (ms) of the raw track ((T, 3)) that lies closest to the smoothed one: smooth(t)
    ~ raw(t - lag). Linear interpolation of the raw track between frames."""
    t = np.arange(len(raw)) / fps
    ok = np.isfinite(raw).all(axis=1) & np.isfinite(smooth).all(axis=1)
    best, best_err = 0.0, np.inf
    for shift_ms in range(0, max_lag_ms + 1):
        shifted = t - shift_ms / 1e3
        inside = ok & (shifted >= t[0])
        if inside.sum() < len(raw) // 2:
            break
        back = np.stack([np.interp(shifted[inside], t[ok], raw[ok, a]) for a in range(3)], axis=1)
        err = float(np.mean(np.sum((smooth[inside] - back) ** 2, axis=1)))
        if err < best_err:
            best, best_err = float(shift_ms), err
    return best


def ramp_lag_ms(speed: float, settings: OneEuroSettings, fps: float = FPS) -> float:
    """The filter's lag behind a point moving at ``speed`` m/s (settled: 3 s after the start)."""
    n = int(5 * fps)
    t = np.arange(n) / fps
    x = np.zeros((n, 1, 3))
    x[:, 0, 0] = np.maximum(0.0, t - 1.0) * speed
    y = filtered(x, t, settings)
    k = int(4 * fps)
    return float((x[k, 0, 0] - y[k, 0, 0]) / speed * 1e3)


def run_smoothing(
    *,
    body,
    database,
    settings: OneEuroSettings = OneEuroSettings(),
    frames: int = 150,
    warmup: int = 30,
    camera: str = "sr4000",
    data_dir=None,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """Simulate, track and filter (see the module docstring); the figures as a dict."""
    motion = load_motion(CLIP, body.rest_joints, data_dir=data_dir, fps=FPS)
    moving = motion.slice_time(0.0, (frames + warmup - 0.5) / FPS)
    k = int(round(STILL_FRAME_S * FPS))
    n = frames + warmup
    still = dataclasses.replace(
        moving,
        root_position=np.repeat(moving.root_position[k : k + 1], n, axis=0),
        rotations=np.repeat(moving.rotations[k : k + 1], n, axis=0),
        joints=None if moving.joints is None else np.repeat(moving.joints[k : k + 1], n, axis=0),
    )
    tracker = Tracker(body, database, mode="hybrid")
    intrinsics, sensor = camera_preset(camera), sensor_preset(camera)
    results: dict = {"settings": dataclasses.asdict(settings), "fps": FPS, "clip": CLIP, "camera": camera}
    results["frames"], results["warmup"] = frames, warmup
    for name, clip in (("still", still), ("moving", moving)):
        recording = simulate_clip(clip, body, intrinsics, sensor, seed=11)
        raw = track_clip(recording, tracker, progress)
        times = np.asarray(recording.timestamps, dtype=np.float64)
        smooth = filtered(raw, times, settings)
        truth = np.asarray(recording.joints, dtype=np.float64)
        raw_w, smooth_w, truth_w = raw[warmup:], smooth[warmup:], truth[warmup:]
        part: dict = {
            "jitter_raw_mm": jitter_mm(raw_w),
            "jitter_smoothed_mm": jitter_mm(smooth_w),
            "jitter_truth_mm": jitter_mm(truth_w),
            "error_raw_mm": float(np.nanmean(np.linalg.norm(raw_w - truth_w, axis=2)) * 1e3),
            "error_smoothed_mm": float(np.nanmean(np.linalg.norm(smooth_w - truth_w, axis=2)) * 1e3),
        }
        part["jitter_ratio"] = part["jitter_raw_mm"] / part["jitter_smoothed_mm"]
        if name == "moving":
            lags = {j: lag_ms(raw_w[:, i], smooth_w[:, i], FPS) for i, j in enumerate(JOINT_NAMES)}
            speeds = {
                j: float(np.nanmean(np.linalg.norm(np.diff(truth_w[:, i], axis=0), axis=1)) * FPS)
                for i, j in enumerate(JOINT_NAMES)
            }
            weights = np.array([speeds[j] for j in JOINT_NAMES])
            part["lag_ms"] = lags
            part["speed_m_s"] = speeds
            part["lag_speed_weighted_ms"] = float(np.dot([lags[j] for j in JOINT_NAMES], weights) / weights.sum())
            part["lag_hands_ms"] = float(np.mean([lags[j] for j in HANDS]))
            part["speed_hands_m_s"] = float(np.mean([speeds[j] for j in HANDS]))
            part["lag_max_ms"] = float(max(lags.values()))
        results[name] = part
    results["ramp_lag_ms"] = {f"{v:g}": ramp_lag_ms(v, settings) for v in RAMP_SPEEDS}
    results["frame_ms"] = 1e3 / FPS
    results["target"] = {"jitter_ratio_min": 3.0, "lag_max_ms": 1e3 / FPS}
    moving_lag = results["moving"]["lag_speed_weighted_ms"]
    results["target"]["met"] = bool(results["still"]["jitter_ratio"] >= 3.0 and moving_lag <= 1e3 / FPS)
    return results


def markdown(results: dict, *, header: str) -> str:
    """The report as markdown: the settings, the still and moving figures, the ramps."""
    s, still, moving = results["settings"], results["still"], results["moving"]
    lines = [
        "# One Euro smoothing of the tracker's joints",
        "",
        header,
        "",
        f"Settings: min_cutoff {s['min_cutoff']:g} Hz, beta {s['beta']:g}, d_cutoff {s['d_cutoff']:g} Hz; "
        f"{results['camera']}, clip {results['clip']}, {results['frames']} frames at {results['fps']:g} fps "
        f"after {results['warmup']} left out.",
        "",
        "| actor | jitter raw (mm/frame) | smoothed | ratio | error raw (mm) | smoothed | added lag (ms) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
        f"| still | {still['jitter_raw_mm']:.2f} | {still['jitter_smoothed_mm']:.2f} | {still['jitter_ratio']:.1f}x "
        f"| {still['error_raw_mm']:.1f} | {still['error_smoothed_mm']:.1f} | |",
        f"| moving | {moving['jitter_raw_mm']:.2f} | {moving['jitter_smoothed_mm']:.2f} "
        f"| {moving['jitter_ratio']:.1f}x "
        f"| {moving['error_raw_mm']:.1f} | {moving['error_smoothed_mm']:.1f} | {moving['lag_speed_weighted_ms']:.0f} "
        f"(speed-weighted; hands and wrists {moving['lag_hands_ms']:.0f} at {moving['speed_hands_m_s']:.2f} m/s) |",
        "",
        "Lag behind a ramp (the filter alone): "
        + ", ".join(f"{v} m/s {lag:.1f} ms" for v, lag in results["ramp_lag_ms"].items())
        + ".",
        "",
        f"Target (jitter >= 3x, added lag <= {results['target']['lag_max_ms']:.1f} ms): "
        + ("met" if results["target"]["met"] else "not met")
        + ".",
        "",
    ]
    return "\n".join(lines)
