"""Lens distortion: a synthetic distorted depth image of a known scene (a card in front of a tilted
wall, through an Azure Kinect-like lens) resampled to the pinhole image of the same camera."""

from __future__ import annotations

import numpy as np
import pytest

from depthpose.camera import Intrinsics
from depthpose.sources.distortion import Undistorter

#: An Azure Kinect NFOV_UNBINNED depth camera (the reference recording's calibration, rounded).
CAMERA = Intrinsics(504.6, 504.7, 332.8, 348.8, 640, 576)
#: OpenCV's k1, k2, p1, p2, k3, k4, k5, k6 of the same lens (rational radial, about 9 % at the edges).
COEFFICIENTS = (0.548, -0.021, 2.06e-5, -7.21e-5, -0.00265, 0.890, 0.0861, -0.0139)
METRIC_RADIUS = 1.74
CARD_Z = 1.2  # metres: a card facing the camera ...
CARD = (0.45, 0.85, 0.2, 0.6)  # ... spanning x0, x1, y0, y1 (OpenCV frame, metres at CARD_Z), off-centre


def _scene_depth(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Depth (m) along the rays (x, y, 1), and whether the ray meets the card.

    A wall turned 30 degrees about the vertical axis, 2.5 m away on the axis, behind the card.
    """
    nx, nz = np.sin(np.radians(30)), np.cos(np.radians(30))
    wall = 2.5 * nz / (nx * x + nz)
    card = (x * CARD_Z >= CARD[0]) & (x * CARD_Z <= CARD[1]) & (y * CARD_Z >= CARD[2]) & (y * CARD_Z <= CARD[3])
    return np.where(card, CARD_Z, wall), card


def _distort(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lens model written out (Brown-Conrady, rational radial): ideal -> distorted normalised coordinates."""
    k1, k2, p1, p2, k3, k4, k5, k6 = COEFFICIENTS
    r2 = x * x + y * y
    radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
    return (
        x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
        y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y,
    )


def _rays_of_distorted_pixels(xd: np.ndarray, yd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Invert the model by Newton's method (numerical Jacobian); and where it converged."""
    x, y = xd.copy(), yd.copy()
    h = 1e-7
    for _ in range(30):
        fx, fy = _distort(x, y)
        rx, ry = fx - xd, fy - yd
        ax, ay = _distort(x + h, y)
        bx, by = _distort(x, y + h)
        j11, j21, j12, j22 = (ax - fx) / h, (ay - fy) / h, (bx - fx) / h, (by - fy) / h
        det = j11 * j22 - j12 * j21
        x, y = x - (j22 * rx - j12 * ry) / det, y - (-j21 * rx + j11 * ry) / det
    fx, fy = _distort(x, y)
    return x, y, np.hypot(fx - xd, fy - yd) < 1e-9


def _images():
    """(distorted image, pinhole truth, truth's card mask): uint16 mm."""
    u, v = np.meshgrid(np.arange(CAMERA.width, dtype=np.float64), np.arange(CAMERA.height, dtype=np.float64))
    x, y = (u - CAMERA.cx) / CAMERA.fx, (v - CAMERA.cy) / CAMERA.fy
    # The pinhole truth: pixel (u, v) looks along (x, y, 1).
    truth, truth_card = _scene_depth(x, y)
    truth = np.where(x * x + y * y <= METRIC_RADIUS**2, np.rint(truth * 1000), 0).astype(np.uint16)
    # The distorted image: pixel (u, v) looks along the ray whose distorted image is (x, y).
    rx, ry, converged = _rays_of_distorted_pixels(x, y)
    depth, _ = _scene_depth(rx, ry)
    inside = converged & (rx * rx + ry * ry <= METRIC_RADIUS**2)
    distorted = np.where(inside, np.rint(depth * 1000), 0).astype(np.uint16)
    return distorted, truth, truth_card


def test_a_distorted_card_and_wall_undistort_to_the_pinhole_image():
    distorted, truth, truth_card = _images()
    undistort = Undistorter(CAMERA, COEFFICIENTS, metric_radius=METRIC_RADIUS)
    got = undistort(distorted)
    assert got.dtype == np.uint16 and got.shape == CAMERA.shape

    both = (got > 0) & (truth > 0)
    assert both.mean() > 0.8
    card = got == round(CARD_Z * 1000)
    # Near the card's edge (within 1 pixel) the nearest neighbour may pick either side; elsewhere
    # the image is the pinhole one.
    edge = np.zeros_like(truth_card)
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            edge |= np.roll(truth_card, (dv, du), axis=(0, 1)) != truth_card
    wrong_side = both & (card != truth_card)
    assert not (wrong_side & ~edge).any()
    # The wall: the pinhole depth to within what one pixel changes it (the nearest distorted pixel's
    # ray is less than a pixel away), plus the millimetre of rounding.
    wall = both & ~truth_card & ~card & ~edge
    error = np.abs(got.astype(int) - truth.astype(int))[wall]
    per_pixel = np.max(np.abs(np.gradient(truth.astype(float))), axis=0)[wall]  # mm per pixel
    assert np.median(error) <= 1 and np.all(error <= 1 + per_pixel)
    # No depth blended across the card's edge: every reading is the card's or the wall's.
    assert set(np.unique(got)) <= set(np.unique(distorted))

    # The distorted image itself is far from the pinhole one: the test sees the distortion.
    distorted_card = distorted == round(CARD_Z * 1000)
    assert (distorted_card != truth_card).sum() > 20 * (wrong_side.sum() + 1)


def test_zero_coefficients_change_nothing_and_bad_ones_are_refused():
    distorted, _, _ = _images()
    same = Undistorter(CAMERA, (0.0, 0.0, 0.0, 0.0, 0.0))
    assert same.is_identity
    np.testing.assert_array_equal(same(distorted), distorted)
    with pytest.raises(ValueError, match="`coefficients` must be 4, 5 or 8"):
        Undistorter(CAMERA, (0.1, 0.2, 0.3))
    with pytest.raises(ValueError, match="`depth` must be"):
        same(distorted[:10])
