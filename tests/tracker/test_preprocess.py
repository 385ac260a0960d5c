"""Preparation of depth frames (paper Sect. 2): foreground, contour removal, median, points."""

from __future__ import annotations

import doctest
import itertools

import numpy as np
import numpy.testing as npt
import pytest

from depthpose.camera import KINECT, SR4000, Intrinsics
from depthpose.tracker import preprocess as preprocess_module
from depthpose.tracker.preprocess import (
    PreparedFrame,
    PrepParams,
    downsample_depth,
    prepare_frame,
    working_background,
)

SMALL = Intrinsics(60.0, 60.0, 23.5, 17.5, 48, 36)


# --- a slow, obviously right reference --------------------------------------------------------


def reference_downsample(depth, k):
    h, w = depth.shape
    out = np.zeros((h // k, w // k), np.uint16)
    for r, c in itertools.product(range(h // k), range(w // k)):
        values = sorted(v for v in depth[r * k : (r + 1) * k, c * k : (c + 1) * k].ravel() if v)
        out[r, c] = values[(len(values) - 1) // 2] if values else 0
    return out


def reference_prepare(depth, intrinsics, background, params):
    k = params.downsample
    if k > 1:
        depth = reference_downsample(depth, k)
        background = None if background is None else reference_downsample(background, k)
        intrinsics = intrinsics.scaled(1 / k)
    d = depth.astype(np.int64)
    fg = (d >= round(params.min_depth_m * 1000)) & (d <= round(params.max_depth_m * 1000))
    if background is not None:
        b = background.astype(np.int64)
        fg &= (b == 0) | (d + round(params.background_threshold_m * 1000) < b)
    h, w = d.shape
    fill = []
    for r, c in zip(*np.nonzero(d == 0)):
        values = sorted(
            d[i, j]
            for i, j in itertools.product((r - 1, r, r + 1), (c - 1, c, c + 1))
            if 0 <= i < h and 0 <= j < w and fg[i, j]
        )
        if len(values) >= params.fill_min_neighbours:
            fill.append((r, c, values[(len(values) - 1) // 2]))
    for r, c, v in fill:
        d[r, c], fg[r, c] = v, True
    jump = round(params.contour_jump_m * 1000)
    mask = fg.copy()
    for r, c in zip(*np.nonzero(fg)):
        for i, j in itertools.product((r - 1, r, r + 1), (c - 1, c, c + 1)):
            if not (0 <= i < h and 0 <= j < w) or not fg[i, j] or d[i, j] < d[r, c] - jump:
                mask[r, c] = False
    depth_m = np.zeros((h, w), np.float32)
    for r, c in zip(*np.nonzero(mask)):
        values = [
            d[i, j]
            for i, j in itertools.product((r - 1, r, r + 1), (c - 1, c, c + 1))
            if 0 <= i < h and 0 <= j < w and mask[i, j]
        ]
        depth_m[r, c] = np.median(values) / 1000.0
    points = intrinsics.backproject(depth_m) * mask[..., None]
    return mask, depth_m, points, intrinsics


def noisy_scene(seed, intrinsics=SMALL):
    """A wall at 3 m, a person-ish box at 2.2 m with noise, holes, and flying pixels."""
    rng = np.random.default_rng(seed)
    h, w = intrinsics.shape
    background = np.full((h, w), 3000, np.int64) + rng.integers(-10, 10, (h, w))
    depth = background + rng.integers(-10, 10, (h, w))
    depth[6:30, 14:34] = 2200 + rng.integers(-30, 30, (24, 20))  # body
    depth[10:14, 34:44] = 2150  # arm
    depth[rng.random((h, w)) < 0.015] = 0  # dropouts
    flying = rng.random((h, w)) < 0.02
    depth[flying] = rng.integers(2200, 3000, flying.sum())  # mixed pixels
    background[rng.random((h, w)) < 0.02] = 0  # holes in the model
    return depth.astype(np.uint16), background.astype(np.uint16)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("with_background", [True, False])
def test_prepare_matches_the_reference(seed, with_background):
    depth, background = noisy_scene(seed)
    background = background if with_background else None
    params = PrepParams(min_points=10)
    frame = prepare_frame(depth, SMALL, background, params=params)
    mask, depth_m, points, _ = reference_prepare(depth, SMALL, background, params)
    npt.assert_array_equal(frame.mask, mask)
    npt.assert_allclose(frame.depth_m, depth_m, rtol=0, atol=1e-6)
    npt.assert_allclose(frame.points, points, rtol=0, atol=1e-5)
    assert frame.n_points == mask.sum() > 100
    if with_background:  # the wall is gone, the body is there
        assert (frame.depth_m[frame.mask] < 2.5).all()
        assert frame.mask[10:25, 18:30].mean() > 0.5


def test_prepare_with_downsampling_matches_the_reference():
    depth, background = noisy_scene(2)
    block = np.ones((2, 2), np.uint16)
    depth, background = np.kron(depth, block), np.kron(background, block)
    big = SMALL.scaled(2.0)
    params = PrepParams(downsample=2, min_points=10)
    frame = prepare_frame(depth, big, background, params=params)
    mask, depth_m, points, intrinsics = reference_prepare(depth, big, background, params)
    assert frame.intrinsics == intrinsics and frame.mask.shape == (36, 48)
    npt.assert_array_equal(frame.mask, mask)
    npt.assert_allclose(frame.points, points, rtol=0, atol=1e-5)


def test_cloud_pixels_and_centroid_describe_the_mask():
    depth, background = noisy_scene(3)
    frame = prepare_frame(depth, SMALL, background)
    assert isinstance(frame, PreparedFrame)
    npt.assert_array_equal(frame.cloud, frame.points[frame.mask])
    npt.assert_array_equal(frame.pixels, np.argwhere(frame.mask))
    npt.assert_allclose(frame.centroid, frame.cloud.astype(np.float64).mean(axis=0), atol=1e-6)
    # each point projects back onto its pixel
    npt.assert_allclose(SMALL.project(frame.cloud), frame.pixels[:, ::-1], atol=1e-3)
    assert (frame.points[~frame.mask] == 0).all() and (frame.depth_m[~frame.mask] == 0).all()


def test_a_frame_restricted_to_part_of_its_body_describes_that_part():
    depth, background = noisy_scene(3)
    frame = prepare_frame(depth, SMALL, background)
    part = frame.mask.copy()
    part[:, : SMALL.width // 2] = False  # the right half of the image only
    restricted = frame.restricted_to(part)
    npt.assert_array_equal(restricted.mask, part)
    npt.assert_array_equal(restricted.cloud, frame.points[part])
    npt.assert_array_equal(restricted.pixels, np.argwhere(part))
    assert restricted.n_points == part.sum() < frame.n_points
    npt.assert_allclose(restricted.centroid, restricted.cloud.astype(np.float64).mean(axis=0), atol=1e-6)
    assert (restricted.depth_m[~part] == 0).all() and (restricted.points[~part] == 0).all()
    npt.assert_array_equal(restricted.depth_m[part], frame.depth_m[part])
    assert (frame.depth_m[frame.mask] > 0).all()  # the original is left as it was


def test_no_person_is_a_state_not_an_error():
    empty = prepare_frame(np.zeros(SR4000.shape, np.uint16), SR4000)
    assert not empty.has_person and empty.n_points == 0 and not empty.mask.any()
    assert np.isnan(empty.centroid).all() and empty.cloud.shape == (0, 3)
    wall = np.full(SR4000.shape, 3000, np.uint16)
    assert not prepare_frame(wall, SR4000, wall).has_person  # only background
    speck = np.zeros(SR4000.shape, np.uint16)
    speck[50:60, 50:60] = 2000  # 8x8 = 64 points < 100
    frame = prepare_frame(speck, SR4000)
    assert frame.n_points == 64 and not frame.has_person
    assert prepare_frame(speck, SR4000, params=PrepParams(min_points=64)).has_person


def test_background_threshold_and_valid_range():
    h, w = 12, 60
    intr = Intrinsics(60.0, 60.0, 29.5, 5.5, w, h)
    background = np.full((h, w), 3000, np.uint16)
    background[:, 50:] = 0  # no model reading there
    depth = np.full((h, w), 3000, np.uint16)
    depth[:, 0:10] = 2970  # 3 cm nearer: noise
    depth[:, 10:20] = 2900  # 10 cm nearer: foreground
    depth[:, 20:30] = 3100  # behind the background
    depth[:, 30:40] = 200  # nearer than 0.3 m
    depth[:, 40:50] = 0  # no reading
    depth[:, 50:60] = 7000  # no model, but beyond 6 m
    params = PrepParams(min_points=1)
    frame = prepare_frame(depth, intr, background, params=params)
    cols = np.flatnonzero(frame.mask.any(axis=0))
    npt.assert_array_equal(cols, np.arange(11, 19))  # the 10 cm band minus its rim
    depth[:, 50:60] = 5000  # no model reading: foreground
    frame = prepare_frame(depth, intr, background, params=params)
    npt.assert_array_equal(np.flatnonzero(frame.mask.any(axis=0)), np.r_[11:19, 51:59])


def test_contour_removal_deletes_the_rim_and_depth_jumps_but_keeps_slopes():
    depth = np.zeros(SR4000.shape, np.uint16)
    depth[20:60, 20:80] = 2000  # a plate
    depth[20:60, 50:80] = 2200  # a 20 cm step at column 50
    depth[70:110, 20:80] = 2000 + 20 * np.arange(60, dtype=np.uint16)  # slanted: 2 cm per pixel
    frame = prepare_frame(depth, SR4000)
    m = frame.mask
    assert not m[20].any() and not m[59].any() and not m[:, 20].any()  # the rim
    npt.assert_array_equal(np.flatnonzero(m[40, :90]), np.r_[21:50, 51:79])  # the step's far side goes
    npt.assert_array_equal(np.flatnonzero(m[90, :90]), np.arange(21, 79))  # the slope stays
    assert m.sum() == 38 * (29 + 28) + 38 * 58


def test_flying_pixels_between_surfaces_are_removed():
    depth = np.zeros(SR4000.shape, np.uint16)
    depth[30:80, 30:60] = 2000
    depth[30:80, 61:90] = 2600
    depth[30:80, 60] = 2300  # mixed pixels at the edge
    frame = prepare_frame(depth, SR4000)
    assert not frame.mask[:, 60:62].any() and frame.mask[31:79, 59].all()  # the near side stays
    body = frame.depth_m[frame.mask]
    assert ((body < 2.05) | (body > 2.55)).all()  # no depth in between is left


def test_dropouts_inside_the_body_are_filled_not_holes():
    depth = np.zeros(SR4000.shape, np.uint16)
    depth[20:60, 20:60] = 2500
    depth[40, 40] = 0  # one dropout in the middle
    depth[30, 21] = 0  # one next to the rim
    frame = prepare_frame(depth, SR4000)
    assert frame.mask[39:42, 39:42].all()  # no 3x3 hole
    npt.assert_allclose(frame.depth_m[40, 40], 2.5)
    # A one-pixel crack closes (6 foreground neighbours); a two-pixel gap (3) stays a gap.
    depth[:, 40] = 0
    assert prepare_frame(depth, SR4000).mask[25:55, 40].all()
    depth[:, 41] = 0
    frame = prepare_frame(depth, SR4000)
    assert not frame.mask[:, 39:43].any()


def test_median_filter_removes_impulses_and_keeps_a_ramp():
    depth = np.zeros(SR4000.shape, np.uint16)
    depth[20:60, 20:60] = 2500 + 5 * np.arange(40, dtype=np.uint16)[None, :]  # 5 mm per column
    depth[40, 40] += 40  # a 4 cm spike (below the jump)
    frame = prepare_frame(depth, SR4000)
    assert frame.mask[40, 40]
    npt.assert_allclose(frame.depth_m[40, 40], (2500 + 5 * 20) / 1000, atol=1e-6)
    # away from the rim (where only one side is valid) a linear ramp is its own median
    npt.assert_allclose(frame.depth_m[30, 22:58], (2500 + 5 * np.arange(2, 38)) / 1000, atol=1e-6)


def test_downsample_depth_is_the_lower_median_of_valid_readings():
    rng = np.random.default_rng(5)
    depth = rng.integers(500, 4000, (48, 64)).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.4] = 0
    for k in (2, 4):
        npt.assert_array_equal(downsample_depth(depth, k), reference_downsample(depth, k))
    block = np.array([[0, 2000], [1500, 0]], np.uint16)
    assert downsample_depth(block, 2)[0, 0] == 1500  # the nearer of two readings
    assert downsample_depth(np.zeros((2, 2), np.uint16), 2)[0, 0] == 0


def test_downsampling_keeps_the_geometry():
    """A plate seen at 640x480 and prepared at 320x240 and 160x120 stays where it is."""
    depth = np.zeros(KINECT.shape, np.uint16)
    depth[100:300, 200:420] = 1500
    full = prepare_frame(depth, KINECT)
    for k in (2, 4):
        frame = prepare_frame(depth, KINECT, params=PrepParams(downsample=k))
        assert frame.intrinsics == KINECT.scaled(1 / k) and frame.mask.shape == (480 // k, 640 // k)
        npt.assert_allclose(frame.centroid, full.centroid, atol=0.005)
        npt.assert_allclose(frame.cloud.min(axis=0), full.cloud.min(axis=0), atol=0.01 * k)


def test_a_block_beyond_the_downsampling_need_not_divide_the_image():
    """Block 6 of a 640x480 frame: 106x80, the last 4 columns left out; the plate stays where it is,
    and a background given at the working resolution gives the same frame as at the camera's."""
    depth = np.zeros(KINECT.shape, np.uint16)
    depth[100:300, 200:420] = 1500
    background = np.full(KINECT.shape, 3000, np.uint16)
    full = prepare_frame(depth, KINECT, background)
    params = PrepParams(downsample=2)
    frame = prepare_frame(depth, KINECT, background, params=params, block=6)
    assert frame.mask.shape == (80, 106) and (frame.intrinsics.width, frame.intrinsics.height) == (106, 80)
    assert frame.intrinsics.fx == pytest.approx(KINECT.fx / 6) and frame.intrinsics.cx == KINECT.scaled(1 / 6).cx
    npt.assert_allclose(frame.centroid, full.centroid, atol=0.01)
    working = working_background(background, KINECT.shape, 6)
    assert working.shape == (80, 106)
    npt.assert_array_equal(prepare_frame(depth, KINECT, working, params=params, block=6).mask, frame.mask)
    with pytest.raises(ValueError, match="`block` must be a multiple"):
        prepare_frame(depth, KINECT, params=params, block=3)
    with pytest.raises(ValueError, match="`max_points`"):
        PrepParams(max_points=-1)


def test_bad_arguments_are_refused():
    depth = np.zeros(SR4000.shape, np.uint16)
    with pytest.raises(ValueError, match="`depth_mm`.*uint16"):
        prepare_frame(depth.astype(np.float32), SR4000)
    with pytest.raises(ValueError, match="`depth_mm`.*shape"):
        prepare_frame(np.zeros((10, 10), np.uint16), SR4000)
    with pytest.raises(ValueError, match="`background_mm`"):
        prepare_frame(depth, SR4000, np.zeros((144, 175), np.uint16))
    with pytest.raises(TypeError, match="`intrinsics`"):
        prepare_frame(depth, np.array([220.0, 220.0, 87.5, 71.5]))
    with pytest.raises(ValueError, match="`params.downsample`"):
        prepare_frame(depth, SR4000, params=PrepParams(downsample=5))
    with pytest.raises(ValueError, match="`downsample`"):
        PrepParams(downsample=0)
    with pytest.raises(ValueError, match="`background_threshold_m`"):
        PrepParams(background_threshold_m=float("nan"))
    with pytest.raises(ValueError, match="`min_depth_m`"):
        PrepParams(min_depth_m=7.0)
    with pytest.raises(ValueError, match="`factor`"):
        downsample_depth(depth, 7)


def test_docstring_examples():
    result = doctest.testmod(preprocess_module)
    assert result.attempted > 0 and result.failed == 0
