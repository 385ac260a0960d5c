"""A tilted camera (a camera on a shelf looking down): the features stage levels it by the floor
of the background frame (``depthpose.tracker.floor.LevelView``), the results stay in the
camera's frame."""

import numpy as np
import pytest

from depthpose.body import load_body_model
from depthpose.camera import camera_preset
from depthpose.motion.files import load_motion
from depthpose.sim.scene import Scene
from depthpose.sim.sensor import sensor_preset
from depthpose.sim.simulate import Placement, simulate_clip
from depthpose.tracker.database_build import load_or_build_default_database
from depthpose.tracker.evaluate import track_recording
from depthpose.tracker.preprocess import PrepParams
from depthpose.tracker.tracker import Tracker, TrackerParams

#: Never level: the paper's tracker, which takes the camera as level.
UNLEVELLED = TrackerParams(prep=PrepParams(level_min_tilt_deg=float("inf")))


@pytest.fixture(scope="module")
def setup(data_dir):
    body = load_body_model(data_dir)
    database = load_or_build_default_database(body, data_dir=data_dir)
    actor = load_body_model(data_dir, "female1605")  # not the tracking model
    motion = load_motion("02_05", actor.rest_joints, data_dir=data_dir, fps=30).slice_time(0.0, 1.5)
    camera = camera_preset("kinect-half")

    def simulated(pitch: float, height: float, distance: float, roll: float = 0.0):
        scene = Scene(floor_y=-height, wall_z=6.5, pitch_deg=pitch, roll_deg=roll)
        return simulate_clip(
            motion, actor, camera, sensor_preset("kinect-half"), scene=scene, placement=Placement(distance), seed=4
        )

    return body, database, simulated


def test_a_camera_looking_down_tracks_as_well_as_a_level_one_once_levelled(setup):
    """25 degrees down from 2 m, rolled 5: levelled, the hybrid's error is within 20 % of the
    level camera's on the same motion, and clearly below the unlevelled tracker's (measured
    on 3 s, `depthpose bench accuracy`'s tilt sequences: 36-39 mm levelled at 10-30 degrees
    against 46-65 mm unlevelled, 36 mm level)."""
    body, database, simulated = setup
    level = simulated(0.0, 1.0, 3.5)
    tilted = simulated(25.0, 2.0, 2.8, roll=5.0)
    errors = {
        "level": track_recording(Tracker(body, database), level).errors,
        "levelled": track_recording(tracker := Tracker(body, database), tilted).errors,
        "unlevelled": track_recording(Tracker(body, database, params=UNLEVELLED), tilted).errors,
    }
    mean = {name: 1000 * float(np.nanmean(e)) for name, e in errors.items()}
    print(f"mean joint error (mm): {mean}")
    view = tracker.features.level_view
    assert view is not None and view.tilt_deg == pytest.approx(25.5, abs=1.5)
    assert mean["levelled"] < 1.2 * mean["level"], mean
    assert mean["levelled"] < 0.85 * mean["unlevelled"], mean


def test_a_level_camera_is_left_alone_and_the_results_are_in_the_camera_frame(setup):
    body, database, simulated = setup
    level = simulated(0.0, 1.0, 3.5)
    tracker = Tracker(body, database)
    assert all(tracker.track(depth, level.intrinsics, level.background).has_person for depth in level.depth[:3])
    assert tracker.features.level_view is None  # the floor is level: nothing to undo
    tilted = simulated(20.0, 1.8, 3.0)
    tracker = Tracker(body, database)
    estimate = tracker.track(tilted.depth[0], tilted.intrinsics, tilted.background)
    view = tracker.features.level_view
    features = tracker.features.extract(tilted.depth[0], tilted.intrinsics, tilted.background)
    np.testing.assert_allclose(features.to_camera, view.to_camera)
    assert features.intrinsics == view.intrinsics != tilted.intrinsics
    # The estimate is the camera's: its joints near the true ones (camera frame), and its
    # extrema the features' turned into the camera's frame.
    assert float(np.nanmean(np.linalg.norm(estimate.joints - tilted.joints[0], axis=1))) < 0.1
    np.testing.assert_allclose(estimate.extrema20, features.extrema @ view.to_camera.T, atol=1e-9)
    joints = estimate.orientations.joints()
    np.testing.assert_allclose(joints, estimate.joints, atol=1e-9)  # the orientations turned alike
