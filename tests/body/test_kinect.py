"""The Kinect SDK's joints on the rig: offsets in each joint's bone frame, scaled with stature."""

from __future__ import annotations

import numpy as np
import pytest

from depthpose.body import load_body_model
from depthpose.body.kinect import KINECT_OFFSETS_M, REFERENCE_STATURE_M, kinect_joints
from depthpose.camera import camera_preset
from depthpose.geometry import rotvec_to_matrix
from depthpose.kinematics import forward_kinematics
from depthpose.motion.files import load_motion
from depthpose.sim.scene import Scene
from depthpose.sim.sensor import sensor_preset
from depthpose.sim.simulate import Placement, place_motion, simulate_clip
from depthpose.skeleton import JOINT_INDEX, N_JOINTS


@pytest.fixture(scope="module")
def body(data_dir):
    return load_body_model(data_dir)


def test_offsets_turn_with_their_bone_and_scale_with_stature(body):
    rotations = np.tile(np.eye(3), (N_JOINTS, 1, 1))
    rotations[0] = rotvec_to_matrix([0.0, np.pi / 2, 0.0])  # turned a quarter about +Y
    positions, glob = forward_kinematics(body.rest_joints, np.zeros(3), rotations)
    got = kinect_joints(positions, glob)
    hc = JOINT_INDEX["HipCenter"]
    np.testing.assert_allclose(got[hc] - positions[hc], glob[hc] @ KINECT_OFFSETS_M[hc], atol=1e-12)
    assert got[hc, 1] - positions[hc, 1] == pytest.approx(KINECT_OFFSETS_M[hc, 1])  # up stays up
    tall = kinect_joints(positions, glob, stature_m=1.25 * REFERENCE_STATURE_M)
    np.testing.assert_allclose(tall - positions, 1.25 * (got - positions), atol=1e-12)
    # The SDK's HipCenter sits above the rig's, near the top of the pelvis; wrists and hands are the rig's.
    assert KINECT_OFFSETS_M[hc, 1] > 0.10
    for name in ("ElbowLeft", "WristLeft", "HandLeft", "ElbowRight", "WristRight", "HandRight"):
        assert not KINECT_OFFSETS_M[JOINT_INDEX[name]].any()


def test_a_body_and_a_simulated_recording_use_the_same_joints(data_dir, body):
    actor = body.scaled(1.1)
    motion = load_motion("02_05", actor.rest_joints, data_dir=data_dir, fps=30.0).slice_time(0.0, 0.1)
    placement = Placement(distance_m=3.5)
    recording = simulate_clip(
        motion, actor, camera_preset("sr4000"), sensor_preset("sr4000"), placement=placement, seed=1
    )
    root, rotations = place_motion(motion, actor, Scene(), placement)
    np.testing.assert_allclose(recording.joints, actor.kinect_joints(root, rotations), atol=1e-6)
    rig = actor.joint_positions(root, rotations)
    assert (
        np.linalg.norm(recording.joints[:, JOINT_INDEX["HipCenter"]] - rig[:, JOINT_INDEX["HipCenter"]], axis=-1).min()
        > 0.1
    )
