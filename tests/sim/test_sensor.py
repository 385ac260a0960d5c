"""Sensor models: the kernel against a numpy reference, and the statistics of each effect."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import numpy.testing as npt
import pytest

from depthpose.camera import KINECT_HALF, SR4000, Intrinsics
from depthpose.sim.render import render_depth
from depthpose.sim.scene import Scene, box_mesh, stand_in_body
from depthpose.sim.sensor import SENSOR_PRESETS, SensorModel, sensor_preset

# ----------------------------------------------------------------------------- reference


def reference_edges(z, jump_m, jump_rel):
    """4-neighbour depth edges and the depth across them, with array shifts."""
    best = np.zeros(z.shape)
    partner = z.copy()
    edge = np.zeros(z.shape, dtype=bool)
    padded = np.pad(z, 1, constant_values=np.nan)  # NaN: outside the image, never an edge
    for dv, du in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        other = padded[1 + dv : 1 + dv + z.shape[0], 1 + du : 1 + du + z.shape[1]]
        with np.errstate(invalid="ignore"):
            jump = np.abs(other - z)
            is_edge = (jump > np.maximum(jump_m, jump_rel * np.minimum(z, other))) & (jump > best)
        best = np.where(is_edge, jump, best)
        partner = np.where(is_edge, other, partner)
        edge |= is_edge
    return edge & np.isfinite(z), partner


def reference_incidence_deg(z, cam):
    """Angle between ray and surface normal from the cross product of the point-cloud tangents."""
    points = cam.backproject(np.where(np.isfinite(z), z, 0.0)).astype(np.float64)
    finite = np.isfinite(z)
    tangents = []
    for axis in (1, 0):  # d/du, d/dv as the one-sided difference of smaller |dz|
        step = np.diff(points, axis=axis)
        ok = np.diff(finite.astype(int), axis=axis) == 0
        ok &= np.take(finite, range(1, z.shape[axis]), axis=axis)
        dz = np.where(ok, np.abs(step[..., 2]), np.inf)
        pad = [(0, 0), (0, 0), (0, 0)]
        pad[axis] = (0, 1)
        fwd, fwd_dz = np.pad(step, pad), np.pad(dz, pad[:2], constant_values=np.inf)
        pad[axis] = (1, 0)
        bwd, bwd_dz = np.pad(step, pad), np.pad(dz, pad[:2], constant_values=np.inf)
        use_fwd = fwd_dz < bwd_dz
        tangent = np.where(use_fwd[..., None], fwd, bwd)
        # Without a finite neighbour the slope is 0: the tangent of a fronto-parallel surface.
        lone = np.isinf(np.minimum(fwd_dz, bwd_dz))
        flat = np.zeros_like(tangent)
        if axis == 1:
            flat[..., 0] = -np.where(finite, z, 0.0) / cam.fx
        else:
            flat[..., 1] = -np.where(finite, z, 0.0) / cam.fy
        tangents.append(np.where(lone[..., None], flat, tangent))
    normal = np.cross(tangents[0], tangents[1])
    with np.errstate(invalid="ignore"):  # no surface: 0 / 0, replaced below
        cos = np.abs((normal * points).sum(-1)) / (np.linalg.norm(normal, axis=-1) * np.linalg.norm(points, axis=-1))
    return np.degrees(np.arccos(np.clip(np.where(finite, cos, 1.0), 0.0, 1.0)))


def reference_shadow(z, cam, baseline_m):
    """Pixels hidden from a projector at X = +baseline, by brute force over each row."""
    shadow = np.zeros(z.shape, dtype=bool)
    w = np.arange(z.shape[1]) + cam.fx * baseline_m / z  # inf depth -> w = u
    for v in range(z.shape[0]):
        for u in range(1, z.shape[1]):
            shadow[v, u] = np.isfinite(z[v, u]) and np.any(w[v, :u] > w[v, u])
    return shadow


def reference_sense(model, depth, normal, uniform):
    """Numpy restatement of every step of SensorModel.apply (see its module docstring)."""

    def chance(p):
        return min(1.0, p * model.noise_scale)

    truth = np.where(np.isfinite(depth) & (depth > 0), depth, np.inf).astype(np.float64)
    edge, partner = reference_edges(truth, model.edge_jump_m, model.edge_jump_rel)
    random = uniform.size > 0
    z = truth.copy()
    if random and model.flying_prob > 0:
        p = chance(model.flying_prob)
        fly = edge & np.isfinite(partner) & (uniform[0] < p)
        z[fly] += (uniform[0][fly] / p) * (partner[fly] - z[fly])
    z = z * (1.0 + model.bias_scale) + model.bias_m
    if normal.size:
        with np.errstate(invalid="ignore"):  # inf - inf where there is no surface
            z = z + model.noise_scale * (model.sigma_a_m + model.sigma_b_per_m * z * z) * normal
    if model.disparity_step_per_m:
        s = model.disparity_step_per_m
        with np.errstate(divide="ignore", invalid="ignore"):
            level = np.rint(1.0 / (z * s))
            z = np.where(z > 0, np.where(level > 0, 1.0 / (s * level), np.inf), z)
    missing = ~np.isfinite(truth)
    if random:
        keep = (1.0 - chance(model.dropout_prob)) * np.where(edge, 1.0 - chance(model.edge_dropout_prob), 1.0)
        if model.grazing_dropout_prob:
            ramp = np.clip(
                (reference_incidence_deg(truth, model.camera) - model.grazing_start_deg)
                / (90.0 - model.grazing_start_deg),
                0.0,
                1.0,
            )
            keep = keep * (1.0 - chance(model.grazing_dropout_prob) * ramp)
        missing |= uniform[1] >= keep
    if model.shadow_baseline_m:
        missing |= reference_shadow(truth, model.camera, model.shadow_baseline_m)
    with np.errstate(invalid="ignore"):
        missing |= ~((z >= model.min_range_m) & (z <= model.max_range_m))
        mm = np.rint(z * 1000.0)
        missing |= ~(mm <= 65535)
    return np.where(missing, 0, mm).astype(np.uint16)


# ----------------------------------------------------------------------------- helpers

SMALL = Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48)


def body_scene(camera, distance_m=3.2):
    vertices, faces = stand_in_body(distance_m=distance_m)
    return Scene().compose(render_depth(vertices, faces, camera), camera)


def box_scene(camera, *, z_box=2.0, z_wall=4.5):
    """A box (front face at z_box) in front of a wall: straight vertical depth edges."""
    vertices, faces = box_mesh([0.0, 0.0, z_box + 0.25], [0.8, 0.8, 0.5])
    depth = render_depth(vertices, faces, camera)
    return np.minimum(depth, np.float32(z_wall))


def draws(shape, seed=0):
    rng = np.random.default_rng(seed)
    return rng.standard_normal(shape, dtype=np.float32), rng.random((2,) + shape, dtype=np.float32)


def only(**params):
    """A sensor with nothing but the given parameters (all effects off otherwise)."""
    return SensorModel(name="test", **params)


# ----------------------------------------------------------------------------- kernel vs reference


@pytest.mark.parametrize("name", sorted(SENSOR_PRESETS))
@pytest.mark.parametrize("scale", [1.0, 3.0])
def test_kernel_matches_reference_on_a_body_in_the_scene(name, scale):
    model = sensor_preset(name).heavy(scale)
    camera = model.camera if name != "kinect" else KINECT_HALF
    model = replace(model, camera=camera)  # the full Kinect reference would be slow
    depth = body_scene(camera)
    depth[:3, :5] = np.nan  # missing input pixels too
    normal, uniform = draws(depth.shape)
    got = model.apply_drawn(depth, normal, uniform)
    want = reference_sense(model, depth, normal, uniform)
    assert got.dtype == np.uint16 and got.shape == depth.shape
    npt.assert_array_equal(got, want)


def test_kernel_matches_reference_on_a_random_depth_image():
    rng = np.random.default_rng(11)
    depth = rng.uniform(0.3, 6.0, size=SMALL.shape).astype(np.float32)
    depth[rng.random(SMALL.shape) < 0.1] = np.inf
    model = replace(sensor_preset("kinect"), camera=SMALL)
    normal, uniform = draws(SMALL.shape, seed=5)
    npt.assert_array_equal(model.apply_drawn(depth, normal, uniform), reference_sense(model, depth, normal, uniform))


def test_incidence_reference_is_right_on_the_floor():
    """The floor's normal is +Y: cos(angle) = |ry| / |r| for the ray r of each pixel."""
    depth = Scene(floor_y=-1.0, wall_z=np.inf).background_depth(SR4000)
    rows = np.arange(int(SR4000.cy) + 2, SR4000.height)
    ry = (SR4000.cy - rows) / SR4000.fy
    rx = (SR4000.cx - np.arange(SR4000.width)) / SR4000.fx
    want = np.degrees(np.arccos(np.abs(ry)[:, None] / np.sqrt(rx[None, :] ** 2 + ry[:, None] ** 2 + 1)))
    npt.assert_allclose(reference_incidence_deg(depth, SR4000)[rows], want, atol=0.05)


# ----------------------------------------------------------------------------- statistics


@pytest.mark.parametrize("name", ["sr4000", "kinect"])
@pytest.mark.parametrize("z", [1.5, 3.0, 4.5])
def test_gaussian_noise_matches_sigma(name, z):
    preset = sensor_preset(name)
    model = only(sigma_a_m=preset.sigma_a_m, sigma_b_per_m=preset.sigma_b_per_m)
    depth = np.full((100, 100), z, dtype=np.float32)
    mm = model.apply(depth, np.random.default_rng(1)).astype(np.float64)
    sigma_mm = 1000.0 * float(model.sigma(z))
    assert np.all(mm > 0)
    npt.assert_allclose(mm.mean(), 1000.0 * z, atol=3 * sigma_mm / 100)
    npt.assert_allclose(mm.std(), np.hypot(sigma_mm, np.sqrt(1 / 12)), rtol=0.15)


def test_kinect_error_at_3m_is_noise_plus_quantisation():
    """Half a disparity step of noise, quantised: sd about sqrt(sigma^2 + step^2 / 12)."""
    model = replace(
        sensor_preset("kinect"),
        camera=None,
        bias_scale=0.0,
        flying_prob=0.0,
        edge_dropout_prob=0.0,
        dropout_prob=0.0,
        grazing_dropout_prob=0.0,
        shadow_baseline_m=0.0,
    )
    mm = model.apply(np.full((100, 100), 3.0, dtype=np.float32), np.random.default_rng(2))
    step = 2.85e-3 * 9.0
    expected = 1000.0 * np.hypot(float(model.sigma(3.0)), step / np.sqrt(12))
    npt.assert_allclose(mm.std(), expected, rtol=0.15)
    assert 14.0 < expected < 18.0  # Nguyen et al. (2012) measured about 14 mm at 3 m


def test_heavy_noise_multiplies_sigma():
    model = only(sigma_a_m=0.002, sigma_b_per_m=0.0005)
    depth = np.full((100, 100), 2.0, dtype=np.float32)
    light = model.apply(depth, np.random.default_rng(3)).std()
    heavy = model.heavy(3.0).apply(depth, np.random.default_rng(3)).std()
    npt.assert_allclose(heavy / light, 3.0, rtol=0.05)
    npt.assert_allclose(model.heavy(3.0).sigma(2.0), 3.0 * model.sigma(2.0))


def test_quantisation_steps_at_3m_follow_the_disparity_formula():
    step = sensor_preset("kinect").disparity_step_per_m
    model = only(disparity_step_per_m=step)
    depth = np.linspace(2.8, 3.2, 4000, dtype=np.float32)[None, :]
    levels = np.unique(model.apply(depth, np.random.default_rng(0))).astype(np.float64) / 1000.0
    assert 10 <= len(levels) <= 20  # a 2.6 cm step over 40 cm, not 1 mm steps
    gaps = np.diff(levels)
    mid = 0.5 * (levels[1:] + levels[:-1])
    npt.assert_allclose(gaps, step * mid**2, atol=0.0012)  # two roundings to mm
    npt.assert_allclose(step * 3.0**2, 0.02565, atol=1e-5)


def test_noise_off_is_exact_rounding_to_millimetres():
    rng = np.random.default_rng(4)
    depth = rng.uniform(0.0, 70.0, size=(50, 60)).astype(np.float32)
    depth[0, :4] = [np.inf, np.nan, -1.0, 0.0]
    depth[1, :3] = [65.535, 65.536, 0.0004]
    got = SensorModel.off().apply(depth, rng)
    want = np.rint(depth.astype(np.float64) * 1000.0)
    valid = np.isfinite(want) & (want > 0) & (want <= 65535)
    npt.assert_array_equal(got[valid], want[valid])
    assert np.all(got[~valid] == 0)
    assert got[1, 0] == 65535 and got[1, 1] == 0 and got[1, 2] == 0
    assert np.count_nonzero(~valid) > 100  # the range 0-70 m includes readings above 65.535 m


def test_flying_pixels_appear_only_at_edges_between_the_two_depths():
    depth = box_scene(SR4000)
    model = only(flying_prob=1.0)
    got = model.apply(depth, np.random.default_rng(5)).astype(np.float64)
    exact = np.rint(depth.astype(np.float64) * 1000.0)
    changed = got != exact
    edge, _ = reference_edges(depth.astype(np.float64), model.edge_jump_m, model.edge_jump_rel)
    assert changed.sum() > 0.9 * edge.sum() > 100
    assert not np.any(changed & ~edge)
    assert np.all((got[changed] >= 2000) & (got[changed] <= 4500))
    # Mixed values spread over the gap, not just near the two surfaces.
    assert np.std(got[changed]) > 500


def test_flying_chance_is_per_edge_pixel():
    depth = box_scene(SR4000)
    got = only(flying_prob=0.3).apply(depth, np.random.default_rng(6))
    edge, _ = reference_edges(depth.astype(np.float64), 0.05, 0.03)
    changed = got != np.rint(depth.astype(np.float64) * 1000.0)
    npt.assert_allclose(changed.sum() / edge.sum(), 0.3, atol=0.06)


def test_random_and_edge_dropout_rates():
    depth = box_scene(SR4000)
    got = only(dropout_prob=0.1, edge_dropout_prob=0.5).apply(depth, np.random.default_rng(7))
    edge, _ = reference_edges(depth.astype(np.float64), 0.05, 0.03)
    missing = got == 0
    npt.assert_allclose(missing[~edge].mean(), 0.1, atol=0.01)
    npt.assert_allclose(missing[edge].mean(), 1 - 0.9 * 0.5, atol=0.08)


def test_grazing_dropout_follows_the_incidence_angle():
    depth = Scene(floor_y=-1.0, wall_z=np.inf).background_depth(SR4000)
    model = only(camera=SR4000, grazing_start_deg=60.0, grazing_dropout_prob=1.0)
    missing = model.apply(depth, np.random.default_rng(8)) == 0
    angle = reference_incidence_deg(depth, SR4000)
    floor = np.isfinite(depth)
    expected = np.clip((angle - 60.0) / 30.0, 0.0, 1.0)
    assert np.all(missing[~floor])
    npt.assert_allclose(missing[floor].mean(), expected[floor].mean(), atol=0.02)
    near_rows, far_rows = floor[-5:], floor[int(SR4000.cy) + 2 : int(SR4000.cy) + 7]
    assert missing[-5:][near_rows].mean() < missing[int(SR4000.cy) + 2 : int(SR4000.cy) + 7][far_rows].mean()


def test_projector_shadow_is_a_band_right_of_the_foreground():
    depth = box_scene(KINECT_HALF, z_box=2.0, z_wall=4.5)
    model = only(camera=KINECT_HALF, shadow_baseline_m=0.075)
    got = model.apply(depth, np.random.default_rng(9))
    row = KINECT_HALF.height // 2
    box_cols = np.flatnonzero(depth[row] < 3.0)
    width = KINECT_HALF.fx * 0.075 * (1 / 2.0 - 1 / 4.5)  # 6.2 px
    shadow_cols = np.flatnonzero(got[row] == 0)
    assert shadow_cols.min() == box_cols.max() + 1  # right after the box ...
    assert abs(len(shadow_cols) - width) <= 1  # ... as wide as the parallax
    assert np.all(got[row, : box_cols.min()] > 0)  # nothing on the lit side
    npt.assert_array_equal(got == 0, reference_shadow(depth.astype(np.float64), KINECT_HALF, 0.075))


def test_bias_offset_and_scale():
    depth = np.full((20, 20), 2.0, dtype=np.float32)
    got = only(bias_m=0.005, bias_scale=0.01).apply(depth, np.random.default_rng(0))
    assert np.all(got == 2025)


def test_range_limits():
    depth = np.array([[0.3, 0.6, 7.9, 8.1]], dtype=np.float32)
    got = only(min_range_m=0.5, max_range_m=8.0).apply(depth, np.random.default_rng(0))
    npt.assert_array_equal(got, [[0, 600, 7900, 0]])


def test_same_seed_same_frame():
    model = sensor_preset("sr4000")
    depth = body_scene(SR4000)
    a = model.apply(depth, np.random.default_rng(42))
    npt.assert_array_equal(a, model.apply(depth, np.random.default_rng(42)))
    assert np.any(a != model.apply(depth, np.random.default_rng(43)))


def test_preset_figures():
    sr4000, kinect = sensor_preset("sr4000"), sensor_preset("kinect")
    npt.assert_allclose(sr4000.sigma(2.0), 0.004)  # datasheet repeatability at 2 m
    npt.assert_allclose(kinect.sigma(5.0), 0.0371, atol=1e-4)  # about 4 cm at 5 m with quantisation
    assert sr4000.disparity_step_per_m == 0 and sr4000.shadow_baseline_m == 0
    assert sensor_preset("kinect-half").camera == KINECT_HALF
    # The default scene's wall is inside every preset's range.
    assert all(p.max_range_m > Scene().wall_z for p in SENSOR_PRESETS.values())


def test_parameters_are_standard_json():
    for model in [*SENSOR_PRESETS.values(), SensorModel.off()]:
        params = json.loads(json.dumps(model.to_dict(), allow_nan=False))
        assert params["name"] == model.name and params["noise_scale"] == model.noise_scale
    assert SensorModel.off().to_dict()["max_range_m"] is None  # no limit
    assert sensor_preset("sr4000").to_dict()["camera"]["width"] == 176


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="unknown sensor 'sr3000'; choose one of sr4000"):
        sensor_preset("sr3000")
    with pytest.raises(ValueError, match="`flying_prob` must be a probability"):
        only(flying_prob=1.5)
    with pytest.raises(ValueError, match="need `camera`"):
        only(shadow_baseline_m=0.075)
    with pytest.raises(ValueError, match="`depth_m` must be"):
        sensor_preset("sr4000").apply(np.zeros((10, 10), dtype=np.float32), np.random.default_rng())
    with pytest.raises(ValueError, match="`depth_m` must be"):
        SensorModel.off().apply(np.zeros((10, 10), dtype=np.uint16), np.random.default_rng())
    with pytest.raises(ValueError, match="`uniform` must be"):
        SensorModel.off().apply_drawn(
            np.zeros((4, 4), np.float32), np.empty((0, 0), np.float32), np.zeros((1, 4, 4), np.float32)
        )
