"""Simulated recordings: the actor in the room, with ground truth (foundation issue)."""

import numpy as np
import pytest
from scipy import ndimage

from depthpose.body import load_body_model
from depthpose.camera import KINECT_HALF, SR4000
from depthpose.cli import main
from depthpose.motion.files import load_motion
from depthpose.recording import Recording
from depthpose.sim.scene import Scene
from depthpose.sim.sensor import SensorModel, sensor_preset
from depthpose.sim.simulate import Placement, place_motion, simulate_clip
from depthpose.skeleton import JOINT_INDEX


@pytest.fixture(scope="module")
def body(data_dir):
    return load_body_model(data_dir)


@pytest.fixture(scope="module")
def walk(body, data_dir):
    return load_motion("02_01", body.rest_joints, data_dir=data_dir, fps=30).slice_time(0.0, 1.0)


def test_ground_truth_joints_project_onto_the_silhouette(body, data_dir):
    boxing = load_motion("02_05", body.rest_joints, data_dir=data_dir, fps=30).slice_time(0.0, 2.0)
    rec = simulate_clip(boxing, body, SR4000, SensorModel.off())
    background = rec.background.astype(np.int32)
    for t in range(0, len(rec), 5):
        actor = (rec.depth[t] > 0) & (rec.depth[t].astype(np.int32) < background - 20)
        near = ndimage.binary_dilation(actor, iterations=2)  # "inside or next to"
        uv = np.round(SR4000.project(rec.joints[t])).astype(int)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < SR4000.width) & (uv[:, 1] >= 0) & (uv[:, 1] < SR4000.height)
        assert inside.all(), f"frame {t}: a joint is out of the image"
        hits = near[uv[:, 1], uv[:, 0]]
        assert hits.all(), f"frame {t}: joints {np.flatnonzero(~hits)} off the silhouette"


def test_the_actor_stands_on_the_floor_facing_the_camera(body, walk):
    scene = Scene()
    root, rotations = place_motion(walk, body, scene, Placement())
    joints = body.joint_positions(root, rotations)
    lowest = min(body.skin(r, rot)[:, 1].min() for r, rot in zip(root, rotations))
    assert scene.floor_y <= lowest <= scene.floor_y + 0.02
    # Facing the camera: the actor's left hand side is the camera's right (-X).
    left = joints[:, 4] - joints[:, 8]  # ShoulderLeft - ShoulderRight
    assert np.mean(left[:, 0] < 0) > 0.9
    assert np.all(np.abs(root[:, 2].mean() - Placement().distance_m) < 0.01)


def test_turned_and_scaled_actor(body, walk):
    big = body.scaled(1.1)
    rec = simulate_clip(
        walk.slice_time(0.0, 0.2),
        big,
        KINECT_HALF,
        sensor_preset("kinect-half"),
        placement=Placement(turn_deg=60.0),
        seed=3,
    )
    assert rec.depth.shape == (6, 240, 320) and rec.meta["actor"].startswith("male1591@1.1")
    j = rec.joints[0]
    left = j[4] - j[8]
    # Turned by 60 degrees to their left: the shoulder line is no longer parallel to the image.
    angle = np.degrees(np.arctan2(abs(left[2]), abs(left[0])))
    assert 45 < angle < 75
    # The rig's joints (the recording holds the Kinect SDK's, depthpose.body.kinect): bones scaled.
    root, rotations = place_motion(walk.slice_time(0.0, 0.2), big, Scene(), Placement(turn_deg=60.0))
    rig = big.joint_positions(root, rotations)
    np.testing.assert_allclose(rec.joints, big.kinect_joints(root, rotations), atol=1e-6)
    thigh = np.linalg.norm(rig[:, 13] - rig[:, 12], axis=1)  # HipLeft -> KneeLeft
    np.testing.assert_allclose(thigh, 1.1 * np.linalg.norm(body.rest_joints[13] - body.rest_joints[12]), rtol=1e-5)


def test_simulate_command_writes_a_recording(tmp_path, data_dir):
    out = tmp_path / "walk.npz"
    assert (
        main(
            [
                "--data",
                str(data_dir),
                "simulate",
                "--motion",
                "02_01",
                "--frames",
                "12",
                "--seed",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    rec = Recording.load(out)
    assert rec.depth.shape == (12, 144, 176) and rec.has_joints and rec.background is not None
    assert rec.meta["camera"] == "sr4000" and rec.meta["motion"] == "02_01.amc"
    np.testing.assert_allclose(np.diff(rec.timestamps), 1 / 30)


def test_simulate_command_sets_the_actors_mesh_and_height(tmp_path, data_dir):
    out = tmp_path / "base.npz"
    assert (
        main(
            [
                "--data",
                str(data_dir),
                "simulate",
                "--motion",
                "02_01",
                "--frames",
                "2",
                "--actor",
                "base",
                "--height",
                "1.9",
                "--noise",
                "off",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    rec = Recording.load(out)
    assert rec.meta["actor"] == "base@1.90m"
    head, feet = JOINT_INDEX["Head"], [JOINT_INDEX["FootLeft"], JOINT_INDEX["FootRight"]]
    head_above_feet = rec.joints[:, head, 1] - rec.joints[:, feet, 1].min(axis=1)
    assert np.all((head_above_feet > 1.7) & (head_above_feet < 1.85))  # 1.57 m for the 1.66 m mesh


def test_simulate_command_errors(tmp_path, data_dir, capsys):
    assert main(["--data", str(data_dir), "simulate", "--motion", "99_99", "--out", str(tmp_path / "x.npz")]) == 1
    assert "no CMU clip '99_99'" in capsys.readouterr().err
    bad = tmp_path / "bad.amc"
    (tmp_path / "bad.asf").write_text(":version 1.10\n")
    bad.write_text("junk\n")
    assert main(["simulate", "--motion", str(bad), "--out", str(tmp_path / "x.npz")]) == 1
    assert "bad" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["simulate", "--motion", "02_01", "--camera", "webcam", "--out", str(tmp_path / "x.npz")])
    for bad in (["--actor", "robot"], ["--height", "0"], ["--height", "-1.7"]):
        with pytest.raises(SystemExit):
            main(["simulate", "--motion", "02_01", *bad, "--out", str(tmp_path / "x.npz")])
    assert "--height: must be a finite number > 0" in capsys.readouterr().err
