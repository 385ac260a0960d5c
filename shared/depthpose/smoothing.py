"""Smoothing of joint positions over time: the One Euro filter, per joint.

The raw poses jitter: the depth sensor's noise moves a still person's joints by a few
millimetres from frame to frame. A low-pass filter removes jitter but lags behind motion, and
the stronger it smooths the more it lags. The One Euro filter (Casiez, Roussel and Vogel, CHI
2012), the standard for interactive input, changes its cutoff frequency with the speed: a
joint at rest is smoothed hard (little jitter), a moving one lightly (little lag).

Per joint, for a position ``x`` at time ``t`` (``dt`` after the previous one)::

    alpha(fc) = r / (r + 1),  r = 2 pi fc dt          # a first-order low-pass at fc Hz
    dx  = (x - x_prev_filtered) / dt                   # velocity, m/s
    edx = edx_prev + alpha(d_cutoff) (dx - edx_prev)   # the velocity, low-passed
    fc  = min_cutoff + beta |edx|                      # |edx|: the joint's 3D speed
    y   = y_prev + alpha(fc) (x - y_prev)

Parameters (:class:`OneEuroSettings`):

``min_cutoff`` (Hz)
    The cutoff of a joint at rest (default 0.3). Lower: less jitter, more lag at slow speeds. A
    first-order low-pass at ``fc`` lags a ramp by ``1 / (2 pi fc)`` seconds (exactly, for the
    discrete filter too), and leaves ``alpha / sqrt(2 - alpha)`` of white noise's frame-to-frame
    motion (at 30 fps and 1 Hz: 0.13, about 8x less jitter).
``beta`` (s/m, i.e. Hz per m/s)
    How fast the cutoff rises with the speed (default 7). Higher: less lag in motion, more jitter
    let through (the noise's own apparent speed raises the cutoff too). The lag at speed ``v`` is
    at most ``1 / (2 pi (min_cutoff + beta v))`` (less: the speed is taken against the lagging
    output, so it is overestimated while the filter lags): with the defaults 15 ms behind a ramp at
    1 m/s, 25 ms at 0.5 m/s (a hand in motion moves at 1-3 m/s), 66 ms at 10 cm/s (7 mm behind),
    0.2 s for a joint drifting at 1 cm/s (2 mm behind).
``d_cutoff`` (Hz)
    The cutoff of the velocity estimate: lower makes the speed, and so the cutoff, steadier, but
    slower to rise when a motion starts (default 1 Hz, the paper's recommendation).

What the defaults give on a still simulated actor and on a moving one, through the whole
tracker, is measured by ``depthpose bench smoothing`` (docs/gateway.md, "Smoothing").

References
----------
G. Casiez, N. Roussel, D. Vogel. 1 Euro Filter: A Simple Speed-based Low-pass Filter for Noisy
Input in Interactive Systems. CHI 2012, 2527-2530. https://gery.casiez.net/1euro/
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The smoothing methods a client, the gateway or fusion may ask for.
SMOOTHING_METHODS: tuple[str, ...] = ("off", "one-euro")


@dataclass(frozen=True)
class OneEuroSettings:
    """The One Euro filter's parameters (see the module docstring for the trade-off)."""

    #: Hz: the cutoff at rest. The defaults are chosen by ``depthpose bench smoothing`` (the
    #: tracker's jitter is not white: an arm's flicker is slower than the sensor's noise).
    min_cutoff: float = 0.3
    beta: float = 7.0  # Hz per m/s: how fast the cutoff rises with a joint's speed
    d_cutoff: float = 1.0  # Hz: the cutoff of the speed estimate
    #: A gap longer than this between two poses (seconds: a person lost, a camera stalled, a
    #: client that stopped reading) starts the filter afresh rather than pulling across it.
    reset_after_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("min_cutoff", "d_cutoff", "reset_after_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"`{name}` must be a finite number > 0, got {value!r}")
        if not (isinstance(self.beta, (int, float)) and math.isfinite(self.beta) and self.beta >= 0):
            raise ValueError(f"`beta` must be a finite number >= 0, got {self.beta!r}")


def smoothing_factor(cutoff_hz: float | np.ndarray, dt_s: float) -> float | np.ndarray:
    """``alpha`` of a first-order low-pass at ``cutoff_hz`` sampled ``dt_s`` apart."""
    r = 2.0 * math.pi * np.asarray(cutoff_hz) * dt_s
    return r / (r + 1.0)


class OneEuroFilter:
    """The One Euro filter of ``n`` points in 3D (a skeleton's joints), each filtered on its own.

    Call it with each sample and its time: it returns the filtered points. A point that is not
    finite (a joint not estimated) passes through as it is and starts afresh when it comes back;
    so does every point after a gap of more than ``reset_after_s`` or a time that goes back.

    Parameters
    ----------
    settings : OneEuroSettings

    Examples
    --------
    >>> f = OneEuroFilter()
    >>> [round(float(f(np.array([[x, 0.0, 2.0]]), t)[0, 0]), 4) for t, x in ((0.0, 0.0), (1 / 30, 0.01))]
    [0.0, 0.0012]
    """

    def __init__(self, settings: OneEuroSettings = OneEuroSettings()) -> None:
        self.settings = settings
        self.reset()

    def reset(self) -> None:
        """Forget the past: the next sample passes through unchanged."""
        self._y: np.ndarray | None = None  # (n, 3) the last output
        self._speed: np.ndarray | None = None  # (n, 3) the low-passed velocity, m/s
        self._t: float | None = None

    def __call__(self, points: np.ndarray, t_s: float) -> np.ndarray:
        """The filtered ``points`` ((n, 3) float, metres) of time ``t_s`` (seconds): (n, 3) float64."""
        x = np.array(points, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"`points` must be (n, 3), got {x.shape}")
        s = self.settings
        dt = None if self._t is None else t_s - self._t
        if self._y is None or self._y.shape != x.shape or dt is None or not 0 <= dt <= s.reset_after_s:
            self._y, self._speed, self._t = x.copy(), np.zeros_like(x), t_s
            return x
        if dt == 0:  # the same time again: nothing new to filter
            return self._y.copy()
        assert self._speed is not None
        valid = (np.isfinite(x).all(axis=1) & np.isfinite(self._y).all(axis=1))[:, None]
        velocity = (x - self._y) / dt
        speed = self._speed + smoothing_factor(s.d_cutoff, dt) * (velocity - self._speed)
        cutoff = s.min_cutoff + s.beta * np.linalg.norm(np.where(valid, speed, 0.0), axis=1)
        y = self._y + np.asarray(smoothing_factor(cutoff, dt))[:, None] * (x - self._y)
        self._y = np.where(valid, y, x)
        self._speed = np.where(valid, speed, 0.0)
        self._t = t_s
        return self._y.copy()
