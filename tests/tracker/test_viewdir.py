"""Viewing direction, its smoothing, and the normalising rotation (paper Sect. 2)."""

from __future__ import annotations

import doctest
import math

import numpy as np
import numpy.testing as npt
import pytest

from depthpose.camera import SR4000
from depthpose.tracker.preprocess import prepare_frame
from depthpose.tracker.viewdir import (
    NormalisingTransform,
    PlaneFit,
    ViewDirectionSmoother,
    ViewDirParams,
    angle_direction,
    fit_view_direction,
    normalise_cloud,
    wrap_angle,
)

CENTRE = np.array([0.1, 0.05, 2.8])


def rot_y(phi):
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def render_box(phi, half, centre=CENTRE, intrinsics=SR4000):
    """Depth (mm) of a box with half-extents ``half`` whose front (-Z face) is turned by ``phi``."""
    h, w = intrinsics.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(intrinsics.cx - u) / intrinsics.fx, (intrinsics.cy - v) / intrinsics.fy, np.ones((h, w))], -1)
    rotation = rot_y(phi)
    origin, direction = rotation.T @ -centre, rays @ rotation  # into box coordinates
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-np.asarray(half) - origin) / direction, (np.asarray(half) - origin) / direction
    near, far = np.nanmax(np.minimum(t1, t2), -1), np.nanmin(np.maximum(t1, t2), -1)
    return np.where((near <= far) & (near > 0), np.round(near * 1000), 0).astype(np.uint16)


def box_cloud(phi, depth_m):
    return prepare_frame(render_box(phi, (0.225, 0.3, depth_m / 2)), SR4000).cloud


def reference_fit(cloud, params=ViewDirParams()):
    """numpy: the plane of the sphere's points, refitted on the slab around it."""
    cloud = cloud.astype(np.float64)
    centroid = cloud.mean(axis=0)
    inside = cloud[np.linalg.norm(cloud - centroid, axis=1) <= params.radius_m]

    def plane(points):
        centre = points.mean(axis=0)
        values, vectors = np.linalg.eigh(np.cov(points.T, bias=True))
        normal = vectors[:, 0] * (-1 if vectors[:, 0] @ centre > 0 else 1)
        return centre, values, normal

    centre, values, normal = plane(inside)
    used = np.ones(len(inside), bool)
    for _ in range(params.refine_iterations):
        inliers = np.abs((inside - centre) @ normal) <= params.inlier_m
        if inliers.sum() < params.min_points or (inliers == used).all():
            break
        used = inliers
        centre, _, normal = plane(inside[used])
    return math.atan2(-normal[0], -normal[2]), normal, values, len(inside), int(used.sum())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fit_matches_the_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    phi = rng.uniform(-0.8, 0.8)
    cloud = box_cloud(phi, 0.15)
    extra = rng.normal(CENTRE, 0.3, (300, 3)).astype(np.float32)  # clutter, partly in the sphere
    cloud = np.vstack([cloud, extra])
    fit = fit_view_direction(cloud)
    ref_phi, ref_normal, ref_values, n, n_used = reference_fit(cloud)
    assert fit.n_points == n and fit.n_inliers == n_used < n
    npt.assert_allclose(fit.phi, ref_phi, atol=1e-9)
    npt.assert_allclose(fit.normal, ref_normal, atol=1e-9)
    npt.assert_allclose(fit.eigenvalues, ref_values, rtol=1e-7, atol=1e-12)


@pytest.mark.parametrize("deg", [-45, -20, 0, 10, 30, 45])
def test_a_turned_plate_gives_its_angle(deg):
    fit = fit_view_direction(box_cloud(math.radians(deg), 0.004))
    assert isinstance(fit, PlaneFit) and fit.valid
    assert abs(math.degrees(fit.phi) - deg) < 1.0
    # oriented towards the camera, and the sign convention: d(phi) is the plate's front normal
    assert fit.normal @ (-fit.centre) > 0
    front = rot_y(math.radians(deg)) @ [0, 0, -1]
    npt.assert_allclose(angle_direction(fit.phi), front, atol=0.02)
    assert fit.weight > 0.9


@pytest.mark.parametrize("deg", [-45, -30, 15, 30, 45])
def test_a_turned_torso_box_gives_its_angle_within_a_few_degrees(deg):
    """A 45 x 60 x 15 cm box: its visible side face tilts a single fit; the refit corrects most."""
    fit = fit_view_direction(box_cloud(math.radians(deg), 0.15))
    assert abs(math.degrees(fit.phi) - deg) < 4.0
    single = fit_view_direction(box_cloud(math.radians(deg), 0.15), params=ViewDirParams(refine_iterations=0))
    assert abs(fit.phi - math.radians(deg)) <= abs(single.phi - math.radians(deg)) + 1e-9


def test_positive_phi_means_the_actor_turned_to_their_left():
    """The actor's left is the camera's -X; turning left moves the chest towards -X."""
    fit = fit_view_direction(box_cloud(math.radians(30), 0.004))
    assert fit.phi > 0 and fit.normal[0] < 0


def test_non_planar_and_elongated_fits_count_less():
    rng = np.random.default_rng(0)
    plate = box_cloud(0.0, 0.004)
    # the visible half of a ball: no thin direction
    xy = rng.uniform(-0.2, 0.2, (4000, 2))
    xy = xy[(xy**2).sum(1) < 0.04]
    ball = np.column_stack([xy, CENTRE[2] - np.sqrt(0.04 - (xy**2).sum(1))]) + [CENTRE[0], CENTRE[1], 0]
    # a strip: 8 cm wide, 90 cm high
    strip = prepare_frame(render_box(0.0, (0.04, 0.45, 0.002)), SR4000).cloud
    w_plate, w_ball, w_strip = (fit_view_direction(c).weight for c in (plate, ball, strip))
    assert w_plate > 0.9
    assert w_ball < 0.2 * w_plate
    assert w_strip < 0.5 * w_plate
    assert fit_view_direction(ball).planarity < 0.6 < fit_view_direction(plate).planarity


def test_degenerate_inputs_give_an_invalid_fit():
    assert not fit_view_direction(np.zeros((0, 3))).valid
    few = fit_view_direction(np.random.default_rng(1).normal(0, 0.1, (10, 3)) + CENTRE)
    assert not few.valid and few.weight == 0.0 and math.isnan(few.phi) and few.n_points == 10
    # a horizontal plate (a table top) has a vertical normal: no viewing direction
    rng = np.random.default_rng(2)
    table = np.column_stack([rng.uniform(-0.3, 0.3, 500), np.full(500, -0.5), rng.uniform(2.5, 3.0, 500)])
    assert not fit_view_direction(table).valid
    with pytest.raises(ValueError, match="`cloud`"):
        fit_view_direction(np.zeros((5, 2)))


def test_only_points_in_the_sphere_are_fitted():
    plate = box_cloud(0.0, 0.004)
    far = plate + [0.0, 0.0, 1.5]  # a second plate 1.5 m behind
    fit = fit_view_direction(np.vstack([plate, far]), plate.mean(axis=0))
    assert fit.n_points == len(plate)
    fit = fit_view_direction(plate, params=ViewDirParams(radius_m=0.1))
    assert fit.n_points < len(plate) / 4


def constant_fit(phi, weight=1.0, valid=True):
    z = np.zeros(3)
    return PlaneFit(valid, phi, z, z, z, 100, 100, 0.9, 0.5, weight)


def test_smoother_takes_the_first_fit_then_converges():
    s = ViewDirectionSmoother()
    assert s.phi is None and s.update(constant_fit(0.0, valid=False)) == 0.0 and s.phi is None
    assert s.update(constant_fit(0.0, weight=0.0)) == 0.0 and s.phi is None  # counts nothing
    assert s.update(constant_fit(0.3)) == pytest.approx(0.3)  # taken as it is
    for _ in range(30):
        phi = s.update(constant_fit(-0.2))
    assert phi == pytest.approx(-0.2, abs=math.radians(0.5))
    # a step is followed gradually: gain * weight of the way per frame
    before = s.phi
    after = s.update(constant_fit(before + 0.4, weight=0.5))
    assert after - before == pytest.approx(ViewDirParams().gain * 0.5 * 0.4)
    s.reset()
    assert s.phi is None


def test_smoother_weights_and_wrap_around():
    s = ViewDirectionSmoother(params=ViewDirParams(gain=0.5))
    s.update(constant_fit(math.radians(179)))
    phi = s.update(constant_fit(math.radians(-179)))  # 2 degrees away, across +-pi
    assert math.degrees(wrap_angle(phi - math.radians(179))) == pytest.approx(1.0)
    assert abs(phi) > math.radians(179)
    held = s.phi
    assert s.update(constant_fit(0.0, weight=0.0)) == held
    assert s.update(constant_fit(0.0, valid=False)) == held
    # a fit that counts less moves less
    a, b = ViewDirectionSmoother(), ViewDirectionSmoother()
    for sm in (a, b):
        sm.update(constant_fit(0.0))
    assert a.update(constant_fit(0.5, weight=0.2)) < b.update(constant_fit(0.5, weight=0.8))


def test_smoothing_a_turning_box_follows_the_turn():
    s = ViewDirectionSmoother()
    angles = np.radians(np.linspace(-30, 30, 13))
    for phi in np.r_[angles, [angles[-1]] * 10]:
        smoothed = s.update(fit_view_direction(box_cloud(phi, 0.004)))
    assert math.degrees(smoothed) == pytest.approx(30, abs=1.0)


def test_wrap_angle():
    npt.assert_allclose(
        wrap_angle(np.array([0.0, math.pi, -math.pi, 3 * math.pi, 4.0, -4.0])),
        [0.0, math.pi, math.pi, math.pi, 4.0 - 2 * math.pi, 2 * math.pi - 4.0],
    )
    assert isinstance(wrap_angle(1.0), float)


@pytest.mark.parametrize("deg", [-45, 0, 30])
def test_normalising_turns_the_actor_to_face_the_camera(deg):
    phi = math.radians(deg)
    plate = box_cloud(phi, 0.004)
    pivot = plate.mean(axis=0)
    t = NormalisingTransform(pivot, phi)
    normalised = t.apply(plate)
    npt.assert_allclose(t.apply(pivot), pivot, atol=1e-12)  # the pivot stays
    npt.assert_allclose(t.apply(pivot + angle_direction(phi)) - pivot, [0, 0, -1], atol=1e-12)
    npt.assert_allclose(t.invert(normalised), plate, atol=1e-6)
    npt.assert_allclose(normalise_cloud(plate, pivot, phi), normalised)
    npt.assert_allclose(normalised[:, 1], plate[:, 1], atol=1e-6)  # about the vertical
    assert abs(math.degrees(fit_view_direction(normalised).phi)) < 1.0
    npt.assert_allclose(t.rotation @ t.rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(t.rotation) == pytest.approx(1.0)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="`pivot`"):
        NormalisingTransform(np.array([0.0, np.nan, 1.0]), 0.0)
    with pytest.raises(ValueError, match="`phi`"):
        NormalisingTransform(np.zeros(3), float("inf"))
    with pytest.raises(ValueError, match="`points`"):
        NormalisingTransform(np.zeros(3), 0.0).apply(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="`radius_m`"):
        ViewDirParams(radius_m=0.0)
    with pytest.raises(ValueError, match="`gain`"):
        ViewDirParams(gain=1.5)


def test_docstring_examples():
    from depthpose.tracker import viewdir

    result = doctest.testmod(viewdir)
    assert result.attempted > 0 and result.failed == 0
