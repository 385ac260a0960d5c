"""Simulated recordings: the actor in the room, with ground truth (foundation issue); several actors
in one room, ground truth per person (issue 13)."""

import numpy as np
import pytest
from scipy import ndimage

from depthpose.body import load_body_model
from depthpose.camera import KINECT_HALF, SR4000
from depthpose.cli import main
from depthpose.motion.files import load_motion
from depthpose.recording import Recording
from depthpose.sim.render import render_depth
from depthpose.sim.scene import Scene
from depthpose.sim.sensor import SensorModel, sensor_preset
from depthpose.sim.simulate import Performer, Placement, place_motion, simulate_actors, simulate_clip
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


# ----------------------------------------------------------------------------- several actors


@pytest.fixture(scope="module")
def pair(body, data_dir):
    """A punching at 2.6 m, 0.3 m to the camera's left; B walking across 4.2 m away behind A."""
    other = load_body_model(data_dir, "female1605")
    punch = load_motion("02_05", body.rest_joints, data_dir=data_dir, fps=30).slice_time(0.0, 1.0)
    walk = load_motion("02_01", other.rest_joints, data_dir=data_dir, fps=30).slice_time(0.0, 1.0)
    return [
        Performer(body, punch, Placement(2.6, lateral_m=0.3)),
        Performer(other, walk, Placement(4.2, lateral_m=0.6, turn_deg=90, to_lateral_m=-0.4)),
    ]


def test_one_actor_is_the_simulator_of_one(body, walk):
    """simulate_clip is simulate_actors of one actor: the frames the one-actor loop made (render,
    room, sensor, in that order from one generator), the same seed, bit for bit."""
    motion = walk.slice_time(0.0, 0.3)
    sensor, scene, placement = sensor_preset("kinect-half"), Scene(wall_z=6.5), Placement(3.0, lateral_m=0.2)
    rec = simulate_clip(motion, body, KINECT_HALF, sensor, scene=scene, placement=placement, seed=7)
    rng = np.random.default_rng(7)
    root, rotations = place_motion(motion, body, scene, placement)
    np.testing.assert_array_equal(rec.background, sensor.apply(scene.background_depth(KINECT_HALF), rng))
    for t in range(motion.n_frames):
        alone = render_depth(body.skin(root[t], rotations[t]), body.triangles, KINECT_HALF)
        np.testing.assert_array_equal(rec.depth[t], sensor.apply(scene.compose(alone, KINECT_HALF), rng))
    np.testing.assert_array_equal(rec.joints, body.kinect_joints(root, rotations).astype(np.float32))
    assert rec.people_names == (body.name,) and rec.format_version == 2
    np.testing.assert_array_equal(rec.people_visible, 1.0)
    assert rec.meta["people"] == [{"actor": body.name, "motion": "02_01.amc", "placement": rec.meta["placement"]}]


def test_several_actors_nearest_surface_and_ground_truth_per_person(pair):
    rec = simulate_actors(pair, KINECT_HALF, SensorModel.off(), scene=Scene(wall_z=6.5))
    assert rec.people_joints.shape == (30, 2, 20, 3) and rec.people_names == ("male1591", "female1605")
    for k, p in enumerate(pair):
        root, rotations = place_motion(p.motion, p.body, Scene(wall_z=6.5), p.placement)
        np.testing.assert_allclose(rec.people_joints[:, k], p.body.kinect_joints(root, rotations), atol=1e-6)
    np.testing.assert_array_equal(rec.joints, rec.people_joints[:, 0])  # one-person tools: the first
    assert [m["actor"] for m in rec.meta["people"]] == ["male1591", "female1605"]
    # Each frame: the nearer surface wins, and the visible share is the far one's pixels not behind the near one.
    scene = Scene(wall_z=6.5)
    poses = [place_motion(p.motion, p.body, scene, p.placement) for p in pair]
    occluded = 0
    for t in (0, 10, 20, 29):
        near, far = (
            render_depth(p.body.skin(root[t], rotations[t]), p.body.triangles, KINECT_HALF)
            for p, (root, rotations) in zip(pair, poses)
        )
        nearest = np.minimum(near, far)
        shown = np.isfinite(nearest)
        np.testing.assert_array_equal(rec.depth[t][shown], np.rint(1000.0 * nearest[shown].astype(np.float64)))
        hidden = np.isfinite(far) & (near < far)
        assert rec.people_visible[t, 0] == 1.0
        assert rec.people_visible[t, 1] == pytest.approx(1 - hidden.sum() / np.isfinite(far).sum(), abs=1e-6)
        occluded += hidden.any()
    assert occluded and np.nanmin(rec.people_visible[:, 1]) < 0.9  # B passes behind A


def test_several_actors_go_through_the_sensor_once(pair):
    """The noise is drawn once per frame for the whole image: away from the nearer actor, the two-actor
    recording is the far actor's alone of the same seed, the room (background) too."""
    sensor = sensor_preset("kinect-half")
    both = simulate_actors(pair, KINECT_HALF, sensor, scene=Scene(wall_z=6.5), seed=4)
    far = simulate_actors(pair[1:], KINECT_HALF, sensor, scene=Scene(wall_z=6.5), seed=4)
    np.testing.assert_array_equal(both.background, far.background)
    near_only = simulate_actors(pair[:1], KINECT_HALF, SensorModel.off(), scene=Scene(wall_z=6.5))
    for t in range(len(both)):
        near = near_only.depth[t].astype(np.int32) < near_only.background.astype(np.int32) - 50
        away = ~ndimage.binary_dilation(near, iterations=8)  # its edges and the projector's shadow (5 px)
        np.testing.assert_array_equal(both.depth[t][away], far.depth[t][away])
        assert not np.array_equal(both.depth[t], far.depth[t])


def test_a_path_moves_the_actor_on_top_of_its_own_motion(body, walk):
    scene = Scene()
    still = place_motion(walk, body, scene, Placement(3.5, lateral_m=-0.5))[0]
    moving = place_motion(walk, body, scene, Placement(3.5, lateral_m=-0.5, to_lateral_m=0.7, to_distance_m=3.0))[0]
    ramp = np.linspace(0.0, 1.0, walk.n_frames)
    np.testing.assert_allclose(moving[:, 0] - still[:, 0], 1.2 * ramp, atol=1e-9)
    np.testing.assert_allclose(moving[:, 2] - still[:, 2], -0.5 * ramp, atol=1e-9)
    np.testing.assert_allclose(moving[:, 1], still[:, 1])
    for bad in (dict(to_distance_m=0.3), dict(to_lateral_m=float("inf")), dict(lateral_m=float("nan"))):
        with pytest.raises(ValueError, match="must be"):
            Placement(**bad)


def test_several_actors_need_the_same_frames(pair):
    short = Performer(pair[1].body, pair[1].motion.slice_time(0.0, 0.5), pair[1].placement)
    with pytest.raises(ValueError, match="actor 1 .female1605. moves for 15 frames at 30 fps, actor 0 for 30"):
        simulate_actors([pair[0], short], KINECT_HALF, SensorModel.off())
    with pytest.raises(ValueError, match="no actor"):
        simulate_actors([], KINECT_HALF, SensorModel.off())


def test_simulate_command_adds_actors(tmp_path, data_dir):
    out = tmp_path / "two.npz"
    args = ["--data", str(data_dir), "simulate", "--motion", "02_05", "--frames", "4", "--camera", "kinect-half"]
    args += ["--distance", "2.6", "--lateral", "0.3", "--noise", "off", "--out", str(out)]
    args += ["--add-actor", "motion=02_01, actor=female1605, distance=4.2, lateral=0.6, turn=90, to-lateral=-0.4"]
    assert main(args) == 0
    rec = Recording.load(out)
    assert rec.format_version == 2 and rec.people_joints.shape == (4, 2, 20, 3)
    assert rec.people_names == ("male1591", "female1605")
    assert [p["motion"] for p in rec.meta["people"]] == ["02_05.amc", "02_01.amc"]
    assert rec.meta["people"][1]["placement"] == {
        "distance_m": 4.2,
        "lateral_m": 0.6,
        "turn_deg": 90.0,
        "to_lateral_m": -0.4,
        "to_distance_m": None,
    }
    assert rec.meta["placement"]["lateral_m"] == 0.3  # the flags: the first actor
    assert np.all(rec.people_joints[:, 1, 0, 2] > 3.5) and np.all(rec.people_joints[:, 0, 0, 2] < 3.0)


@pytest.mark.parametrize(
    "spec, message",
    [
        ("motion=02_01,size=2", "unknown key 'size'; the keys are motion, actor, scale"),
        ("motion=02_01,distance", "'distance' is not KEY=VALUE"),
        ("actor=base", "needs motion=CLIP"),
        ("motion=02_01,distance=far", "distance: must be a number, got 'far'"),
        ("motion=02_01,lateral=inf", "lateral: must be a finite number, got inf"),
        ("motion=02_01,motion=02_05", "motion given twice"),
        ("motion=02_01,actor=robot", "actor must be one of male1591, female1605, proxy741, base, got 'robot'"),
        ("motion=99_99", "no CMU clip '99_99'"),
        ("motion=02_01,distance=0.3", "`distance_m` must be > 0.5 m, got 0.3"),
        ("motion=02_01,start=900", "past the end of the clip"),
    ],
)
def test_simulate_command_refuses_a_bad_actor(tmp_path, data_dir, capsys, spec, message):
    out = tmp_path / "x.npz"
    args = ["--data", str(data_dir), "simulate", "--motion", "02_05", "--frames", "2", "--add-actor", spec]
    assert main(args + ["--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"depthpose: error: --add-actor {spec!r}: ") and message in err and "\n" not in err, err
    assert not out.exists()
