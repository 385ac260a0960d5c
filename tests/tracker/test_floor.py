"""The floor's plane from the empty scene, and the camera's pitch from it (issue: a tilted camera)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from depthpose.camera import camera_preset
from depthpose.sim.scene import Scene
from depthpose.sim.sensor import sensor_preset
from depthpose.tracker.floor import estimate_floor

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
