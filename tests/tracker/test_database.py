"""The pose database (paper Sect. 2): normalisation, greedy sampling, the database and its file format."""

from __future__ import annotations

import json

import numpy as np
import numpy.testing as npt
import pytest

from depthpose.geometry import rotation_about, rotvec_to_matrix
from depthpose.kinematics import forward_kinematics
from depthpose.skeleton import JOINT_INDEX, N_JOINTS
from depthpose.tracker import database as dbm
from depthpose.tracker import database_build as build
from depthpose.tracker.database import DatabaseFormatError, PoseDatabase
from depthpose.tracker.database_build import build_database
from depthpose.tracker.normalise import facing_angle, normalise_pose, yaw_matrix
from depthpose.tracker.sampling import greedy_sample, greedy_sample_reference, nearest_by_pose_distance, pose_distance

# A plausible rest pose in the model frame: +Y up, facing +Z, the body's left at +X (metres).
REST = np.zeros((N_JOINTS, 3))
for _name, _pos in {
    "HipCenter": (0, 1.0, 0),
    "Spine": (0, 1.2, 0.01),
    "ShoulderCenter": (0, 1.45, 0),
    "Head": (0, 1.65, 0),
    "ShoulderLeft": (0.18, 1.42, 0),
    "ElbowLeft": (0.45, 1.42, 0),
    "WristLeft": (0.7, 1.42, 0),
    "HandLeft": (0.78, 1.42, 0),
    "ShoulderRight": (-0.18, 1.42, 0),
    "ElbowRight": (-0.45, 1.42, 0),
    "WristRight": (-0.7, 1.42, 0),
    "HandRight": (-0.78, 1.42, 0),
    "HipLeft": (0.1, 0.95, 0),
    "KneeLeft": (0.1, 0.52, 0),
    "AnkleLeft": (0.1, 0.08, 0),
    "FootLeft": (0.1, 0.02, 0.12),
    "HipRight": (-0.1, 0.95, 0),
    "KneeRight": (-0.1, 0.52, 0),
    "AnkleRight": (-0.1, 0.08, 0),
    "FootRight": (-0.1, 0.02, 0.12),
}.items():
    REST[JOINT_INDEX[_name]] = _pos


def random_poses(n: int, *, seed: int = 0, spread: float = 0.6):
    """n random poses: limbs bent at random, random heading and root position."""
    rng = np.random.default_rng(seed)
    rotations = rotvec_to_matrix(rng.normal(scale=spread, size=(n, N_JOINTS, 3)))
    torso = [
        JOINT_INDEX[j] for j in ("Spine", "ShoulderCenter", "ShoulderLeft", "ShoulderRight", "HipLeft", "HipRight")
    ]  # a rigid-ish torso
    rotations[:, torso] = rotvec_to_matrix(rng.normal(scale=0.1, size=(n, len(torso), 3)))
    yaw = rng.uniform(-np.pi, np.pi, n)
    tilt = rotvec_to_matrix(rng.normal(scale=0.1, size=(n, 3)))
    rotations[:, 0] = yaw_matrix(yaw) @ tilt
    root = rng.uniform(-2, 2, size=(n, 3))
    joints, _ = forward_kinematics(REST, root, rotations)
    return root, rotations, joints, yaw


# --- normalisation ----------------------------------------------------------------------


def test_facing_angle_of_turned_rest_pose_is_the_turn():
    angles = np.linspace(-3.0, 3.0, 13)
    joints = np.einsum("aij,nj->ani", yaw_matrix(angles), REST)
    npt.assert_allclose(facing_angle(joints), angles, atol=1e-9)


def test_facing_angle_is_the_heading_of_a_leaning_torso_whatever_the_limbs():
    _, rotations, _, _ = random_poses(200, seed=1)
    rng = np.random.default_rng(1)
    yaw = rng.uniform(-np.pi, np.pi, 200)
    pitch, roll = rng.uniform(-0.6, 0.6, 200), rng.uniform(-0.4, 0.4, 200)
    rotations[:, 0] = yaw_matrix(yaw) @ np.array(
        [rotation_about("x", p) @ rotation_about("z", r) for p, r in zip(pitch, roll)]
    )
    torso = [
        JOINT_INDEX[j] for j in ("Spine", "ShoulderCenter", "ShoulderLeft", "ShoulderRight", "HipLeft", "HipRight")
    ]
    rotations[:, torso] = np.eye(3)
    joints, _ = forward_kinematics(REST, np.zeros((200, 3)), rotations)
    # Exact but for the roll of the slightly curved rest spine (Spine 1 cm in front): < 0.06 deg.
    npt.assert_allclose(np.angle(np.exp(1j * (facing_angle(joints) - yaw))), 0.0, atol=1e-3)


def test_bent_over_pose_takes_its_heading_from_the_left_right_axis():
    rotations = np.broadcast_to(np.eye(3), (N_JOINTS, 3, 3)).copy()
    rotations[JOINT_INDEX["Spine"]] = rotation_about("x", np.pi / 2)  # upper body bent forward 90 deg
    rotations[0] = rotation_about("y", 0.7)
    joints, _ = forward_kinematics(REST, np.zeros(3), rotations)
    # The hips and the upper body now span no vertical plane; the heading is still 0.7.
    npt.assert_allclose(facing_angle(joints), 0.7, atol=0.05)


def test_normalised_pose_faces_the_camera_with_root_at_origin():
    root, rotations, joints, _ = random_poses(100, seed=2)
    nj, nr = normalise_pose(root, rotations, joints)
    npt.assert_allclose(nj[:, 0], 0.0, atol=1e-12)
    npt.assert_allclose(np.abs(facing_angle(nj)), np.pi, atol=1e-9)  # faces -Z
    left = nj[:, JOINT_INDEX["ShoulderLeft"], 0] - nj[:, JOINT_INDEX["ShoulderRight"], 0]
    assert np.all(left < 0)  # the body's left at -X (camera's right)
    fk, _ = forward_kinematics(REST, np.zeros((100, 3)), nr)
    npt.assert_allclose(fk, nj, atol=1e-12)  # rotations reproduce the joints
    npt.assert_array_equal(nr[:, 1:], rotations[:, 1:])  # only the root turns


def test_normalisation_removes_heading_and_position():
    root, rotations, joints, _ = random_poses(20, seed=3)
    turn = yaw_matrix(1.234)
    moved_root = root @ turn.T + [0.5, 0.1, -2.0]
    moved_rot = rotations.copy()
    moved_rot[:, 0] = turn @ rotations[:, 0]
    moved_joints, _ = forward_kinematics(REST, moved_root, moved_rot)
    a, _ = normalise_pose(root, rotations, joints)
    b, _ = normalise_pose(moved_root, moved_rot, moved_joints)
    npt.assert_allclose(a, b, atol=1e-9)


def test_normalise_rejects_mismatched_shapes():
    root, rotations, joints, _ = random_poses(3)
    with pytest.raises(ValueError, match="`rotations`"):
        normalise_pose(root, rotations[:2], joints)
    with pytest.raises(ValueError, match="`joints`"):
        normalise_pose(root, rotations, joints[:, :5])


# --- pose distance and sampling ---------------------------------------------------------


def test_pose_distance_is_mean_joint_distance():
    a = np.zeros((N_JOINTS, 3))
    b = a.copy()
    b[:10, 0] = 0.3  # half the joints 0.3 m away
    assert pose_distance(a, b) == pytest.approx(0.15)


@pytest.fixture(scope="module")
def cloud():
    _, _, joints, _ = random_poses(400, seed=4, spread=0.35)
    return joints - joints[:, :1]  # root at the origin; the heading still varies


@pytest.mark.parametrize("threshold", [0.15, 0.3])
def test_greedy_sample_matches_reference(cloud, threshold):
    fast = greedy_sample(cloud, threshold=threshold, chunk=7)
    npt.assert_array_equal(fast, greedy_sample_reference(cloud, threshold=threshold))


def test_greedy_sample_covers_inputs_and_keeps_selection_apart(cloud):
    threshold = 0.2
    keep = greedy_sample(cloud, threshold=threshold)
    assert 1 < len(keep) < len(cloud)
    assert len(np.unique(keep)) == len(keep)
    to_selection = pose_distance(cloud[:, None], cloud[keep][None]).min(axis=1)
    assert to_selection.max() < threshold
    pairwise = pose_distance(cloud[keep][:, None], cloud[keep][None])
    pairwise[np.diag_indices(len(keep))] = np.inf
    assert pairwise.min() >= threshold


def test_greedy_sample_reports_progress(cloud):
    calls = []
    keep = greedy_sample(cloud, threshold=0.2, chunk=5, progress=lambda n, d: calls.append((n, d)))
    assert calls[-1][0] == len(keep) and calls[-1][1] < 0.2
    assert [n for n, _ in calls] == sorted(n for n, _ in calls)
    assert all(d >= 0.2 for _, d in calls[:-1])


def test_nearest_by_pose_distance_matches_brute_force(cloud):
    poses, queries = cloud[:300], cloud[300:] + 0.01
    dist, index = nearest_by_pose_distance(poses, queries)
    brute = pose_distance(queries[:, None], poses[None])
    npt.assert_array_equal(index, np.argmin(brute, axis=1))
    npt.assert_allclose(dist, brute.min(axis=1), rtol=1e-6)


def test_greedy_sample_rejects_bad_threshold(cloud):
    with pytest.raises(ValueError, match="`threshold`"):
        greedy_sample(cloud, threshold=0.0)


# --- the database -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def database():
    root, rotations, joints, _ = random_poses(600, seed=5)
    clip_index = np.repeat([0, 1], 300)
    frame_index = np.concatenate([np.arange(300), np.arange(300)])
    return build_database(
        joints,
        rotations,
        root,
        clip_index=clip_index,
        frame_index=frame_index,
        clips=("a_01", "b_02"),
        rest_joints=REST,
        body_model="test",
        threshold=0.25,
        fps=30.0,
        inputs_key="k",
    )


def test_built_database_is_consistent(database):
    db = database
    assert 10 < len(db) < 600
    npt.assert_allclose(db.joints[:, 0], 0.0, atol=1e-6)
    fk, _ = forward_kinematics(REST, np.zeros((len(db), 3)), db.rotations)
    npt.assert_allclose(fk, db.joints, atol=1e-5)
    hands = db.joints[
        :,
        [
            JOINT_INDEX["HandLeft"],
            JOINT_INDEX["HandRight"],
            JOINT_INDEX["FootLeft"],
            JOINT_INDEX["FootRight"],
            JOINT_INDEX["Head"],
        ],
    ]
    npt.assert_array_equal(db.features, hands.reshape(-1, 15))
    clip, frame = db.provenance(3)
    assert clip in ("a_01", "b_02") and 0 <= frame < 300


def test_save_load_round_trip(database, tmp_path):
    path = database.save(tmp_path / "sub" / "poses.npz")
    assert path.exists() and not list(path.parent.glob("*.tmp"))
    back = PoseDatabase.load(path)
    for name in ("joints", "rotations", "clip_index", "frame_index", "rest_joints", "features"):
        npt.assert_array_equal(getattr(back, name), getattr(database, name))
    assert (back.clips, back.threshold, back.fps, back.body_model, back.inputs_key) == (
        database.clips,
        database.threshold,
        database.fps,
        database.body_model,
        database.inputs_key,
    )


def test_load_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="no pose database"):
        PoseDatabase.load(tmp_path / "nope.npz")


def test_load_corrupt_file(database, tmp_path):
    path = tmp_path / "bad.npz"
    path.write_bytes(b"not a zip file")
    with pytest.raises(DatabaseFormatError, match="not a readable pose database"):
        PoseDatabase.load(path)
    good = database.save(tmp_path / "good.npz").read_bytes()
    path.write_bytes(good[: len(good) // 2])
    with pytest.raises(DatabaseFormatError):
        PoseDatabase.load(path)


def test_load_wrong_version(database, tmp_path):
    path = tmp_path / "old.npz"
    arrays = {name: getattr(database, name) for name in dbm._ARRAYS}
    np.savez(path, meta=np.array(json.dumps({"format_version": 0})), **arrays)
    with pytest.raises(DatabaseFormatError, match="format version 0"):
        PoseDatabase.load(path)


def test_body_model_check(database, caplog):
    assert database.check_body_model(REST)
    assert database.check_body_model(REST + 2e-4)  # float noise of a rebuilt model
    other = REST * 1.05
    with pytest.raises(ValueError, match="rebuild it for this body"):
        database.check_body_model(other)
    assert not database.check_body_model(other, strict=False)
    assert "rebuild it" in caplog.text


# --- building from the CMU clips (reference data), the default database, the command ----

SHORT_CLIPS = ("02_01", "03_02")  # two walks, 343 and 365 frames at 120 fps


@pytest.fixture(scope="module")
def body(data_dir):
    from depthpose.body import load_body_model

    return load_body_model(data_dir)


def test_database_clips_default_split(data_dir):
    from depthpose.motion.files import cmu_clip_names

    found = cmu_clip_names(data_dir)
    assert set(build.EVALUATION_CLIPS) <= set(found)
    assert build.database_clips(data_dir) == [c for c in found if c not in build.EVALUATION_CLIPS]
    assert build.database_clips(data_dir, clips=["02_02", "02_01", "02_02"]) == ["02_02"]
    assert build.database_clips(data_dir, clips=["02_01"], exclude=()) == ["02_01"]


def test_database_clips_errors(data_dir, tmp_path):
    with pytest.raises(ValueError, match="unknown clip.*09_99"):
        build.database_clips(data_dir, clips=["02_01", "09_99"])
    with pytest.raises(ValueError, match="`exclude`: unknown clip.*2_01"):
        build.database_clips(data_dir, exclude=["2_01"])
    with pytest.raises(ValueError, match="no clips left"):
        build.database_clips(data_dir, clips=["02_01"], exclude=["02_01"])
    with pytest.raises(FileNotFoundError, match="no CMU clips"):
        build.database_clips(tmp_path / "missing")


@pytest.fixture(scope="module")
def walk_db(data_dir, body):
    return build.build_database_from_clips(SHORT_CLIPS, body, data_dir=data_dir, threshold=0.03)


def test_database_from_clips(walk_db, body):
    db = walk_db
    assert db.clips == SHORT_CLIPS and db.fps == build.DEFAULT_FPS and db.body_model == body.name
    assert db.n_input_frames == 86 + 92  # both clips at 30 fps
    assert 10 < len(db) < db.n_input_frames
    assert db.check_body_model(body.rest_joints)
    fk, _ = forward_kinematics(body.rest_joints, np.zeros((len(db), 3)), db.rotations)
    npt.assert_allclose(fk, db.joints, atol=1e-5)
    npt.assert_allclose(np.abs(facing_angle(db.joints)), np.pi, atol=1e-5)
    head = db.joints[:, JOINT_INDEX["Head"], 1]
    assert np.all(head > 0.4)  # upright walkers, +Y up
    assert {db.provenance(i)[0] for i in range(len(db))} == set(SHORT_CLIPS)


def test_coverage_error_of_a_training_clip_is_below_threshold(walk_db, data_dir):
    errors = build.coverage_error(walk_db, ["02_01", "02_02"], data_dir=data_dir)
    assert len(errors["02_01"]) == 86
    assert errors["02_01"].max() < walk_db.threshold  # its poses were sampled
    assert 0.005 < errors["02_02"].mean() < 0.10  # another walk: close, not identical


def test_default_database_is_cached_and_rebuilt_when_inputs_change(data_dir, body, tmp_cache, monkeypatch):
    monkeypatch.setattr(build, "database_clips", lambda data_dir=None: list(SHORT_CLIPS))
    monkeypatch.setattr(build, "DEFAULT_THRESHOLD_M", 0.05)
    built = build.load_or_build_default_database(body, data_dir=data_dir)
    path = build.default_database_path(body.name)
    assert path.is_file() and path.is_relative_to(tmp_cache)

    def no_build(*args, **kwargs):
        raise AssertionError("rebuilt although the inputs did not change")

    with monkeypatch.context() as m:
        m.setattr(build, "build_database_from_clips", no_build)
        again = build.load_or_build_default_database(body, data_dir=data_dir)
    npt.assert_array_equal(again.joints, built.joints)

    monkeypatch.setattr(build, "DEFAULT_THRESHOLD_M", 0.08)  # other inputs: rebuilt
    coarser = build.load_or_build_default_database(body, data_dir=data_dir)
    assert coarser.threshold == 0.08 and len(coarser) < len(built)
    assert PoseDatabase.load(path).threshold == 0.08

    path.write_bytes(b"garbage")  # unreadable: rebuilt
    assert len(build.load_or_build_default_database(body, data_dir=data_dir)) == len(coarser)


def test_db_build_and_info_commands(data_dir, tmp_path, capsys):
    from depthpose.cli import main

    out = tmp_path / "walks.npz"
    assert (
        main(
            [
                "--data",
                str(data_dir),
                "db",
                "build",
                "--clips",
                *SHORT_CLIPS,
                "--exclude",
                "--threshold",
                "0.05",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    db = PoseDatabase.load(out)
    assert f"poses kept: {len(db)} (threshold 0.05 m)" in text
    assert "input frames: 178 at 30 fps" in text and "clips: 2 (02_01 03_02)" in text
    assert main(["--data", str(data_dir), "db", "info", str(out), "--coverage", "02_02"]) == 0
    text = capsys.readouterr().out
    assert f"poses: {len(db)} (threshold 0.05 m, from 178 frames at 30 fps)" in text
    assert "  02_02 75 " in text  # 298 frames at 120 fps -> 75 at 30


def test_db_commands_report_user_errors(data_dir, tmp_path, capsys):
    from depthpose.cli import main

    assert main(["--data", str(data_dir), "db", "build", "--clips", "02_99", "--out", str(tmp_path / "x.npz")]) == 1
    assert "unknown clip(s) 02_99" in capsys.readouterr().err
    assert main(["--data", str(tmp_path / "nowhere"), "db", "build", "--out", str(tmp_path / "x.npz")]) == 1
    assert "no CMU clips" in capsys.readouterr().err
    assert main(["db", "info", str(tmp_path / "none.npz")]) == 1
    assert "no pose database" in capsys.readouterr().err
