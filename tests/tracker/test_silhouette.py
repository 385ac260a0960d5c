"""The body's silhouette: the nearest-pixel map, how far points lie off it, the cut image edges."""

from __future__ import annotations

import numpy as np
import pytest

from depthpose.camera import Intrinsics
from depthpose.tracker.silhouette import MAP_MARGIN_PX, SILHOUETTE_GROWTH_PX, Silhouette, cut_edges, nearest_surface

CAMERA = Intrinsics(200.0, 200.0, 79.5, 59.5, 160, 120)


def body_depth(rows=slice(30, 90), cols=slice(60, 100), z=3.0) -> np.ndarray:
    depth = np.zeros(CAMERA.shape, dtype=np.float32)
    depth[rows, cols] = z
    return depth


def point_at(u: float, v: float, z: float) -> np.ndarray:
    """The camera-frame point seen at pixel (u, v) at depth z (camera.py's convention)."""
    return np.array([(CAMERA.cx - u) / CAMERA.fx * z, (CAMERA.cy - v) / CAMERA.fy * z, z])


def test_nearest_map_matches_brute_force():
    rng = np.random.default_rng(0)
    depth = body_depth()
    depth[rng.integers(30, 90, 40), rng.integers(60, 100, 40)] = 0.0  # holes inside: grown over
    depth[100, 20] = 2.0  # a speck far from the body
    sil = Silhouette.of(depth, CAMERA)
    grown = np.zeros(CAMERA.shape, dtype=bool)
    on = np.argwhere(depth > 0)
    for dr in range(-SILHOUETTE_GROWTH_PX, SILHOUETTE_GROWTH_PX + 1):
        for dc in range(-SILHOUETTE_GROWTH_PX, SILHOUETTE_GROWTH_PX + 1):
            r, c = np.clip(on[:, 0] + dr, 0, 119), np.clip(on[:, 1] + dc, 0, 159)
            grown[r, c] = True
    row0, col0 = sil.frame[:2]
    h, w = sil.nearest.shape[:2]
    assert row0 == max(30 - MAP_MARGIN_PX - SILHOUETTE_GROWTH_PX, 0) and col0 == 0  # the map holds the speck
    targets = np.argwhere(grown)
    for r, c in [(row0, col0), (row0 + h - 1, col0 + w - 1), (60, 55), (60, 120), (40, 80)]:
        got = sil.nearest[r - row0, c - col0]
        assert grown[got[0], got[1]]
        best = np.min(np.hypot(targets[:, 0] - r, targets[:, 1] - c))
        # DIST_MASK_3 is an approximate distance: the nearest pixel found is at most 1.5 px worse.
        assert np.hypot(got[0] - r, got[1] - c) <= best + 1.5


def test_outside_distance_on_off_and_behind():
    sil = Silhouette.of(body_depth(), CAMERA)
    z = 3.0
    assert sil.outside_m(point_at(80, 60, z)[None])[0] == 0.0  # on the body
    off = sil.outside_m(
        np.stack([point_at(100 + SILHOUETTE_GROWTH_PX + 10, 60, z), point_at(80, 20, z), point_at(80, 60, -1.0)])
    )
    # 10 pixels right of the grown silhouette at 3 m and f = 200: 15 cm; above it by
    # 30 - 20 - growth pixels; behind the camera: not off.
    np.testing.assert_allclose(
        off[:2], [10 * z / CAMERA.fx, (30 - SILHOUETTE_GROWTH_PX - 20) * z / CAMERA.fy], atol=1.6 * z / CAMERA.fx
    )
    assert off[2] == 0.0


def test_points_beyond_a_cut_edge_are_out_of_view_not_off():
    depth = body_depth(rows=slice(40, 120))  # the bottom edge cuts the body
    sil = Silhouette.of(depth, CAMERA)
    assert sil.cut.tolist() == [False, True, False, False]
    below = point_at(80, 140, 3.0)  # below the image: out of view
    right = point_at(180, 80, 3.0)  # beyond an edge that does not cut it
    got = sil.outside_m(np.stack([below, right]))
    assert got[0] == 0.0 and got[1] > 0.5


def test_empty_image_and_bad_shape():
    sil = Silhouette.of(np.zeros(CAMERA.shape, dtype=np.float32), CAMERA)
    assert not sil.cut.any() and sil.outside_m(point_at(10, 10, 2.0)[None])[0] == 0.0
    with pytest.raises(ValueError, match="must be"):
        Silhouette.of(np.zeros((10, 10)), CAMERA)
    with pytest.raises(ValueError, match=r"`points` must be \(n, 3\)"):
        sil.outside_m(np.zeros(3))


def test_cut_edges():
    depth = np.zeros((20, 30))
    depth[18, 10] = 1.0
    np.testing.assert_array_equal(cut_edges(depth), [False, True, False, False])
    depth[5, 0] = 1.0
    np.testing.assert_array_equal(cut_edges(depth), [False, True, True, False])
    assert not cut_edges(np.zeros((0, 0))).any()


@pytest.mark.parametrize("radius", [0, 2])
def test_nearest_surface_is_the_least_reading_within_the_radius_and_zero_elsewhere(radius):
    """Against a brute-force window minimum, with readings at the image's corner and edge
    (where the window leaves the image: beyond it nothing is seen) and two bodies."""
    rng = np.random.default_rng(1)
    depth = np.zeros(CAMERA.shape, dtype=np.float32)
    depth[40:70, 50:60] = rng.uniform(2.0, 3.0, (30, 10))
    depth[0, 0], depth[119, 80], depth[60, 159] = 1.5, 2.5, 3.5
    depth[100:103, 10:12] = 1.0
    expected = np.zeros_like(depth)
    for r in range(depth.shape[0]):
        for c in range(depth.shape[1]):
            window = depth[max(r - radius, 0) : r + radius + 1, max(c - radius, 0) : c + radius + 1]
            readings = window[window > 0]
            expected[r, c] = readings.min() if readings.size else 0.0
    np.testing.assert_array_equal(nearest_surface(depth, radius), expected)
    assert not nearest_surface(np.zeros(CAMERA.shape, np.float32), radius).any()
