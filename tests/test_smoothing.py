"""The One Euro filter (depthpose.smoothing) on synthetic signals: a still point with noise
(jitter), ramps and a step (lag), missing joints, gaps, the parameters' checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from depthpose.smoothing import OneEuroFilter, OneEuroSettings, smoothing_factor

FPS = 30.0
FRAME_MS = 1e3 / FPS


def run(filter_: OneEuroFilter, x: np.ndarray, fps: float = FPS) -> np.ndarray:
    return np.stack([filter_(x[k], k / fps) for k in range(len(x))])


def jitter(x: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(x, axis=0), axis=2).mean())


def test_a_still_skeleton_with_sensor_noise_jitters_at_least_3x_less():
    rng = np.random.default_rng(3)
    still = np.array([0.1, 0.9, 2.5]) + np.zeros((20, 3))
    for sigma in (0.002, 0.005, 0.01):  # 2-10 mm of noise per coordinate
        noisy = still + rng.normal(0.0, sigma, (300, 20, 3))
        smooth = run(OneEuroFilter(), noisy)
        ratio = jitter(noisy[30:]) / jitter(smooth[30:])
        assert ratio >= 3.0, (sigma, ratio)
        # and it stays where the point is (no drift): the mean error shrinks too
        assert np.abs(smooth[30:] - still).mean() < np.abs(noisy[30:] - still).mean()


def test_without_motion_a_constant_passes_unchanged():
    x = np.tile([[0.3, -0.2, 3.0]], (20, 1))
    f = OneEuroFilter()
    for k in range(10):
        np.testing.assert_array_equal(f(x, k / FPS), x)


@pytest.mark.parametrize("speed", [0.5, 1.0, 2.0, 3.0])
def test_the_lag_behind_a_ramp_is_at_most_one_frame_at_interaction_speeds(speed):
    t = np.arange(150) / FPS
    x = np.zeros((150, 1, 3))
    x[:, 0, 0] = np.maximum(0.0, t - 1.0) * speed  # still for 1 s, then at `speed` m/s
    y = run(OneEuroFilter(), x)
    lag_ms = (x[120, 0, 0] - y[120, 0, 0]) / speed * 1e3
    s = OneEuroSettings()
    bound_ms = 1e3 / (2 * math.pi * (s.min_cutoff + s.beta * speed))  # a low-pass at the speed's cutoff
    assert 0 < lag_ms <= min(FRAME_MS, bound_ms), lag_ms


def test_a_faster_motion_lags_less_and_a_higher_beta_lags_less():
    def lag(speed: float, beta: float) -> float:
        t = np.arange(120) / FPS
        x = np.zeros((120, 1, 3))
        x[:, 0, 1] = t * speed
        y = run(OneEuroFilter(OneEuroSettings(beta=beta)), x)
        return (x[-1, 0, 1] - y[-1, 0, 1]) / speed

    assert lag(2.0, 7.0) < lag(1.0, 7.0) < lag(0.25, 7.0)
    assert lag(1.0, 14.0) < lag(1.0, 7.0) < lag(1.0, 0.0)
    # beta 0 is a plain low-pass at min_cutoff: its ramp lag is exactly 1 / (2 pi fc)
    assert lag(1.0, 0.0) == pytest.approx(1 / (2 * math.pi * OneEuroSettings().min_cutoff), rel=1e-3)


def test_a_step_is_followed_within_a_few_frames():
    x = np.zeros((60, 1, 3))
    x[30:, 0, 2] = 0.30  # a 30 cm jump (a joint re-found elsewhere)
    y = run(OneEuroFilter(), x)
    assert y[29, 0, 2] == 0.0 and 0 < y[30, 0, 2] < 0.30  # it moves at once, not all the way
    settled = next(k for k in range(30, 60) if abs(y[k, 0, 2] - 0.30) < 0.01)
    assert settled - 30 <= 6, settled  # within 1 cm after at most 6 frames (0.2 s)


def test_joints_without_a_position_pass_through_and_start_afresh():
    f = OneEuroFilter()
    a = np.tile([[0.0, 0.0, 2.0]], (3, 1))
    f(a, 0.0)
    b = a.copy()
    b[1] = np.nan  # joint 1 not estimated
    out = f(b + 0.01, 1 / FPS)
    assert np.isnan(out[1]).all() and np.isfinite(out[[0, 2]]).all()
    assert 0 < out[0, 0] < 0.01  # the others are filtered
    back = a + 0.5
    out = f(back, 2 / FPS)
    np.testing.assert_array_equal(out[1], back[1])  # joint 1 starts where it comes back


def test_a_gap_or_a_time_going_back_starts_afresh():
    f = OneEuroFilter(OneEuroSettings(reset_after_s=0.5))
    a = np.zeros((2, 3))
    f(a, 0.0)
    far = a + 1.0
    np.testing.assert_array_equal(f(far, 0.6), far)  # 0.6 s later: no pull across the gap
    np.testing.assert_array_equal(f(a, 0.1), a)  # time went back: a new stream
    again = f(a + 0.1, 0.1)  # the same time again: the last output
    np.testing.assert_array_equal(again, a)


def test_smoothing_factor_is_a_first_order_low_pass():
    assert smoothing_factor(1.0, 1 / FPS) == pytest.approx((2 * math.pi / FPS) / (2 * math.pi / FPS + 1))
    assert smoothing_factor(1e9, 1 / FPS) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"min_cutoff": 0.0}, "`min_cutoff` must be a finite number > 0"),
        ({"d_cutoff": float("nan")}, "`d_cutoff` must be a finite number > 0"),
        ({"beta": -1.0}, "`beta` must be a finite number >= 0"),
        ({"reset_after_s": float("inf")}, "`reset_after_s` must be a finite number > 0"),
    ],
)
def test_bad_parameters_are_refused_naming_them(kwargs, words):
    with pytest.raises(ValueError, match=words):
        OneEuroSettings(**kwargs)


def test_points_must_be_n_by_3():
    with pytest.raises(ValueError, match=r"`points` must be \(n, 3\)"):
        OneEuroFilter()(np.zeros(3), 0.0)
