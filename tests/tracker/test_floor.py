"""The floor's plane from the empty scene, and the camera's pitch from it (issue: a tilted camera)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from depthpose.camera import camera_preset
from depthpose.geometry import camera_tilt
from depthpose.sim.scene import Scene
from depthpose.sim.sensor import sensor_preset
from depthpose.tracker.floor import LevelView, estimate_floor, level_rotation

# (camera, pitch in degrees, camera height in metres): a level camera at hip height, and
# cameras on a shelf looking down 10-30 degrees from up to 2 m.
SETUPS = [(cam, 0, 1.0) for cam in ("kinect", "sr4000")] + [
    (cam, pitch, height) for cam in ("kinect", "sr4000") for pitch in (10, 20, 30) for height in (1.0, 2.0)
]


@pytest.mark.parametrize(("camera", "pitch", "height"), SETUPS)
def test_the_floor_of_the_empty_scene_gives_the_pitch_within_2_degrees(camera, pitch, height):
    intrinsics = camera_preset(camera)
    scene = Scene(floor_y=-height, pitch_deg=pitch)
    background = sensor_preset(camera).apply(scene.background_depth(intrinsics), np.random.default_rng(3))
    floor = estimate_floor(background, intrinsics)
    assert abs(floor.pitch_deg - pitch) < 2.0, floor  # measured: within 0.8 degrees
    assert abs(floor.roll_deg) < 2.0 and abs(floor.height_m - height) < 0.10, floor  # measured: 6 cm
    np.testing.assert_allclose(floor.normal, scene.level_to_camera @ [0.0, 1.0, 0.0], atol=0.035)


@pytest.mark.parametrize(("pitch", "roll"), [(0, 6), (20, 8), (30, -5), (10, -12)])
def test_the_floor_gives_pitch_and_roll_of_a_rolled_camera(pitch, roll):
    intrinsics = camera_preset("kinect-half")
    scene = Scene(floor_y=-1.8, wall_z=6.5, pitch_deg=pitch, roll_deg=roll)
    background = sensor_preset("kinect-half").apply(scene.background_depth(intrinsics), np.random.default_rng(5))
    floor = estimate_floor(background, intrinsics)
    # measured: within 0.3 degrees; the pitch as a ray looks down after the roll (20, 8: 20.2)
    assert abs(floor.roll_deg - roll) < 1.0 and abs(floor.pitch_deg - pitch) < 1.0, floor
    np.testing.assert_allclose(level_rotation(floor.normal), scene.level_to_camera.T, atol=0.03)


def test_the_level_view_sees_the_floor_level_and_every_point_where_a_level_camera_would():
    """A camera looking down 25 degrees and rolled 7: through its :class:`LevelView` the floor's
    rows each lie at one depth (a level camera's floor), a point of the real image lands at the
    level camera's projection of the turned point with the turned point's depth, and the view
    holds the whole real image with its principal point inside."""
    camera = camera_preset("kinect-half")
    scene = Scene(floor_y=-1.5, wall_z=6.5, pitch_deg=25, roll_deg=7)
    metres = scene.background_depth(camera)
    background = np.where(np.isfinite(metres), np.round(metres * 1000), 0).astype(np.uint16)
    view = LevelView.turned(scene.level_to_camera.T, camera)
    level = view.warp(background)
    assert level.shape == view.intrinsics.shape and level.dtype == np.uint16
    assert view.tilt_deg == pytest.approx(math.degrees(math.acos(scene.level_to_camera[1, 1])))
    assert 0 <= view.intrinsics.cx <= view.intrinsics.width and 0 <= view.intrinsics.cy <= view.intrinsics.height
    # The nearest real pixel's depth: on the floor 3 m away a pixel's step is Z^2 / (h fy) = 20 mm.
    floor_rows = [r for r in range(level.shape[0]) if (level[r] > 0).sum() > 100 and level[r].max() < 3000]
    spreads = [np.ptp(level[r][level[r] > 0]) for r in floor_rows]
    assert len(floor_rows) > 50 and max(spreads) <= 25, max(spreads)
    rng = np.random.default_rng(0)
    u, v = rng.integers(20, camera.width - 20, 400), rng.integers(20, camera.height - 20, 400)
    near = background[v, u] < 3000
    u, v = u[near], v[near]
    z = background[v, u] / 1000.0
    points = np.stack([(camera.cx - u) / camera.fx * z, (camera.cy - v) / camera.fy * z, z], 1)
    turned = points @ view.to_level.T
    lu, lv = np.rint(view.intrinsics.project(turned)).astype(int).T
    np.testing.assert_allclose(level[lv, lu] / 1000.0, turned[:, 2], atol=0.025)  # a pixel's step on the floor
    footprint = view.footprint()
    assert footprint[lv, lu].all() and 0.55 < footprint.mean() < 0.95
    assert view.footprint(2).shape == (level.shape[0] // 2, level.shape[1] // 2)
    np.testing.assert_allclose(view.to_camera @ view.to_level, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(camera_tilt(25, 7), scene.level_to_camera)
    with pytest.raises(ValueError, match="uint16"):
        view.warp(background.astype(np.float32))


def test_a_level_scene_renders_as_the_ray_meets_the_floor_and_the_wall():
    intrinsics = camera_preset("sr4000")
    depth = Scene(floor_y=-1.0, wall_z=4.5).background_depth(intrinsics)
    v = np.arange(intrinsics.height)
    ray_y = (intrinsics.cy - v) / intrinsics.fy
    with np.errstate(divide="ignore"):
        expected = np.minimum(np.where(ray_y < 0, -1.0 / ray_y, np.inf), 4.5).astype(np.float32)
    np.testing.assert_array_equal(depth, np.broadcast_to(expected[:, None], intrinsics.shape))


def test_a_camera_looking_down_sees_the_floor_nearer_and_the_wall_higher():
    intrinsics = camera_preset("kinect")
    level = Scene(floor_y=-1.5).background_depth(intrinsics)
    down = Scene(floor_y=-1.5, pitch_deg=25).background_depth(intrinsics)
    bottom = intrinsics.height - 1
    # The bottom row's centre ray points down by pitch + a (a: its angle below the optical
    # axis), meets the floor 1.5 / sin(pitch + a) along itself: depth (camera Z) times cos(a).
    a = math.atan((bottom - intrinsics.cy) / intrinsics.fy)
    expected = 1.5 * math.cos(a) / math.sin(math.radians(25) + a)
    assert float(down[bottom, int(intrinsics.cx)]) == pytest.approx(expected, rel=1e-3)
    assert down[bottom].mean() < level[bottom].mean()
    assert (down[0] > 0).all() and np.isfinite(down).all()


def test_a_scene_without_a_floor_in_view_is_a_clear_error():
    intrinsics = camera_preset("kinect")
    wall_only = sensor_preset("kinect").apply(
        Scene(floor_y=-30.0, wall_z=3.0).background_depth(intrinsics), np.random.default_rng(0)
    )
    with pytest.raises(ValueError, match="no floor in view"):
        estimate_floor(wall_only, intrinsics)
    with pytest.raises(ValueError, match="uint16"):
        estimate_floor(wall_only.astype(np.float32), intrinsics)


def test_scene_pitch_is_checked():
    with pytest.raises(ValueError, match="pitch_deg"):
        Scene(pitch_deg=75.0)
    with pytest.raises(ValueError, match="pitch_deg"):
        Scene(pitch_deg=float("nan"))
    with pytest.raises(ValueError, match="roll_deg"):
        Scene(roll_deg=50.0)


def test_an_actor_simulated_before_a_camera_looking_down_stands_on_its_floor(data_dir):
    from depthpose.body import load_body_model
    from depthpose.motion.files import load_motion
    from depthpose.sim.simulate import simulate_clip
    from depthpose.skeleton import JOINT_INDEX

    body = load_body_model(data_dir)
    motion = load_motion("02_05", body.rest_joints, data_dir=data_dir, fps=30.0).slice_time(0.0, 0.1)
    intrinsics = camera_preset("kinect-half")
    scene = Scene(floor_y=-1.8, pitch_deg=20)
    recording = simulate_clip(motion, body, intrinsics, sensor_preset("kinect-half"), scene=scene, seed=2)
    floor = estimate_floor(recording.background, intrinsics)
    assert abs(floor.pitch_deg - 20) < 2.0 and recording.meta["scene"]["pitch_deg"] == 20
    height = floor.distance_m(recording.joints.reshape(-1, 3)).reshape(len(recording), -1)
    feet = height[:, [JOINT_INDEX["FootLeft"], JOINT_INDEX["FootRight"]]]
    assert (feet > -0.03).all() and (feet < 0.15).all(), feet  # on the floor, whatever the camera's tilt
    assert (height[:, JOINT_INDEX["Head"]] > 1.3).all()
    person = (recording.depth[0] > 0) & (recording.depth[0] < recording.background.astype(np.int64) - 100)
    assert person.sum() > 500  # the actor is in view
