"""The Tracker's contract: bad frames, modes, outputs (paper Sect. 3, Fig. 1)."""

import math

import numpy as np
import pytest

from depthpose.body import load_body_model
from depthpose.camera import SR4000, Intrinsics
from depthpose.motion.files import load_motion
from depthpose.sim.sensor import sensor_preset
from depthpose.sim.simulate import simulate_clip
from depthpose.skeleton import N_JOINTS, TRACKING_STATES
from depthpose.tracker.evaluate import joint_errors, track_recording
from depthpose.tracker.tracker import STAGES, Tracker


@pytest.fixture(scope="module")
def body(data_dir):
    return load_body_model(data_dir)


@pytest.fixture(scope="module")
def boxing(body, data_dir):
    motion = load_motion("02_05", body.rest_joints, data_dir=data_dir, fps=30).slice_time(0.0, 1.0)
    return simulate_clip(motion, body, SR4000, sensor_preset("sr4000"), seed=2)


def test_bad_frames_give_a_clear_error_or_no_person(body):
    tracker = Tracker(body, None, mode="local")
    empty = tracker.track(np.zeros(SR4000.shape, np.uint16), SR4000)
    assert not empty.has_person and empty.winner == "none"
    assert np.isnan(empty.joints).all() and empty.states == ("not_tracked",) * N_JOINTS
    assert "no person" in empty.note
    with pytest.raises(ValueError, match="depth"):
        tracker.track(np.zeros((10, 10), np.uint16), SR4000)
    with pytest.raises(ValueError, match="depth"):
        tracker.track(np.zeros(SR4000.shape, np.float32), SR4000)
    with pytest.raises(ValueError, match="finite"):
        Intrinsics(math.nan, 220.0, 88.0, 72.0, 176, 144)
    with pytest.raises(ValueError, match="background"):
        tracker.track(np.zeros(SR4000.shape, np.uint16), SR4000, np.zeros((5, 5), np.uint16))
    with pytest.raises(ValueError, match="mode"):
        Tracker(body, None, mode="magic")
    with pytest.raises(ValueError, match="database"):
        Tracker(body, None, mode="hybrid")


def test_local_mode_tracks_a_simulated_clip_and_reports_every_stage(body, boxing):
    run = track_recording(Tracker(body, None, mode="local"), boxing)
    first, later = run.estimates[0], run.estimates[1:]
    assert first.has_person and "rest pose" in first.note
    assert all(e.winner == "local" for e in later)
    for est in run.estimates:
        assert set(STAGES) <= set(est.timings_ms) and est.timings_ms["total"] > 0
        assert est.joints.shape == (N_JOINTS, 3) and np.isfinite(est.joints).all()
        assert set(est.states) <= set(TRACKING_STATES[1:])
        assert len(est.extrema5) == 5 and len(est.extrema20) == 20
    # Tracking, not chance: the joints follow the actor within a few decimetres, the
    # body centre within a decimetre.
    errors = run.errors
    assert np.nanmean(errors) < 0.25
    assert np.nanmean(errors[:, 0]) < 0.10


def test_a_lost_actor_resets_and_returns(body, boxing):
    tracker = Tracker(body, None, mode="local")
    tracker.track(boxing.depth[0], boxing.intrinsics, boxing.background)
    assert tracker.previous_pose is not None
    gone = tracker.track(np.zeros_like(boxing.depth[1]), boxing.intrinsics, boxing.background)
    assert not gone.has_person and tracker.previous_pose is None
    back = tracker.track(boxing.depth[2], boxing.intrinsics, boxing.background)
    assert back.has_person and "rest pose" in back.note


def test_joint_errors_on_a_hand_made_case():
    truth = np.zeros((2, N_JOINTS, 3))
    est = truth.copy()
    est[0, 3] = [0.3, 0.4, 0.0]  # one joint 0.5 m off
    est[1] = np.nan  # no pose in frame 1
    err = joint_errors(est, truth)
    assert err[0, 3] == pytest.approx(0.5) and err[0].sum() == pytest.approx(0.5)
    assert np.isnan(err[1]).all()
    with pytest.raises(ValueError, match="joints"):
        joint_errors(np.zeros((3, 3)), np.zeros((3, 3)))


def test_a_frame_with_fewer_than_five_extrema_does_not_raise(body, data_dir):
    """A small speck of a body yields fewer extrema than the lookup labels: the database
    hypothesis falls back to the rest pose instead of raising (found by bench accuracy)."""
    from depthpose.tracker.database_build import load_or_build_default_database
    from depthpose.tracker.tracker import DatabaseLookup, FeatureExtractor

    depth = np.zeros(SR4000.shape, np.uint16)
    depth[60:74, 80:94] = 2500  # a 14x14 blob: few geodesic extrema
    features = FeatureExtractor().extract(depth, SR4000)
    assert features.has_person
    database = load_or_build_default_database(body, data_dir=data_dir)
    features = type(features)(**{**features.__dict__, "extrema": features.extrema[:3]})
    pose = DatabaseLookup(body, database).hypothesis(features, None)
    assert np.isfinite(pose.rotations).all() and np.isfinite(pose.root_position).all()
    estimate = Tracker(body, database).track(depth, SR4000)
    assert estimate.has_person and np.isfinite(estimate.joints).all()


@pytest.mark.parametrize("turn_deg, expected_deg", [(40.0, 40.0), (-100.0, -100.0), (150.0, 0.0)])
def test_the_lookup_normalises_by_the_previous_pose_within_the_gap(body, turn_deg, expected_deg):
    """The lookup's viewing direction is the previous pose's facing when it lies within
    ``previous_facing_gap_deg`` (120) of the frame's plane fit, else the plane fit: seen in the
    rest-pose hypothesis (no database), which faces the normalisation's direction."""
    from depthpose.tracker.localopt import Pose
    from depthpose.tracker.normalise import facing_direction, yaw_matrix
    from depthpose.tracker.tracker import DatabaseLookup, FeatureExtractor, TrackerParams

    depth = np.zeros(SR4000.shape, np.uint16)
    depth[30:120, 70:110] = 2500
    features = FeatureExtractor().extract(depth, SR4000)
    features = type(features)(**{**features.__dict__, "view_angle": 0.0})  # the plane fit: facing the camera

    def facing_deg(pose):
        d = facing_direction(body.joint_positions(pose.root_position, pose.rotations))
        return math.degrees(math.atan2(-d[0], -d[2]))

    rotations = np.tile(np.eye(3), (N_JOINTS, 1, 1))
    rotations[0] = yaw_matrix(math.radians(turn_deg)) @ np.diag([-1.0, 1.0, -1.0])
    previous = Pose(features.centroid + [0.0, -0.1, 0.1], rotations)
    assert facing_deg(previous) == pytest.approx(turn_deg, abs=1.0)
    assert TrackerParams().previous_facing_gap_deg == 120.0
    lookup = DatabaseLookup(body, None)
    assert facing_deg(lookup.hypothesis(features, previous)) == pytest.approx(expected_deg, abs=1.0)
    assert facing_deg(lookup.hypothesis(features, None)) == pytest.approx(0.0, abs=1.0)
    paper = DatabaseLookup(body, None, TrackerParams(previous_facing_gap_deg=0.0))
    assert facing_deg(paper.hypothesis(features, previous)) == pytest.approx(0.0, abs=1.0)


def test_the_features_hold_the_person_alone_not_the_second_one_behind(data_dir):
    """Real Kinect frame 0 of skeltrack-kinect: a second person stands beside and about 0.6 m
    behind the actor.  The body graph drops that person (too far to join); the cloud that the
    fit, the vote and the root estimate use, and the depth of the free-space terms, drop it too
    (before: 25,384 points with it, centroid 23 cm off towards it)."""
    from depthpose.datasets.skeltrack import read_skeltrack
    from depthpose.tracker.preprocess import PrepParams, prepare_frame
    from depthpose.tracker.tracker import FeatureExtractor

    recording = read_skeltrack(data_dir / "skeltrack-kinect")
    depth = recording[0].depth
    params = PrepParams(downsample=2)
    prepared = prepare_frame(depth, recording.intrinsics, params=params)
    features = FeatureExtractor(params).extract(depth, recording.intrinsics)
    assert prepared.n_points > 24_000 and np.percentile(prepared.cloud[:, 2], 95) > 1.9  # both people
    assert 15_000 < len(features.cloud) < 17_000 and features.cloud[:, 2].max() < 1.6  # the actor alone
    assert np.count_nonzero(features.depth_m) == len(features.cloud)
    np.testing.assert_allclose(features.centroid, features.cloud.mean(axis=0, dtype=np.float64), atol=1e-6)
    assert np.linalg.norm(features.centroid - prepared.centroid) > 0.2


@pytest.mark.parametrize("passes", [0, -1, 1.5, True, "2"])
def test_a_bad_number_of_initial_passes_is_refused(passes):
    from depthpose.tracker.tracker import TrackerParams

    with pytest.raises(ValueError, match="initial_passes"):
        TrackerParams(initial_passes=passes)


def test_the_block_size_bounds_a_close_bodys_points_and_comes_back_with_a_margin():
    """Plates at 640x480 stand for bodies at several distances (``max_points`` 3,000): the
    block grows for a near one from the next frame on, returns to 2x2 for a far one, and a
    body at the bound keeps its block rather than switching every frame."""
    from depthpose.camera import KINECT
    from depthpose.tracker.preprocess import PrepParams
    from depthpose.tracker.tracker import FeatureExtractor

    def plate(rows: int, cols: int, depth_mm: int) -> np.ndarray:
        depth = np.zeros(KINECT.shape, np.uint16)
        depth[40 : 40 + rows, 100 : 100 + cols] = depth_mm
        return depth

    near, middle, far = plate(400, 400, 1000), plate(224, 224, 2000), plate(100, 50, 4000)
    extractor = FeatureExtractor(PrepParams(downsample=2, max_points=3000))
    seen = []
    for depth in (near, near, middle, middle, middle, far, far):
        features = extractor.extract(depth, KINECT)
        seen.append((features.intrinsics.width, len(features.cloud), features.has_person))
    widths = [w for w, _, _ in seen]
    assert widths[:2] == [320, 80]  # 2x2, then 8x8: 160,000 pixels -> ~2,400 points
    assert seen[1][1] <= 3000 < seen[0][1]
    # 50,176 pixels (~43,000 points at the camera's resolution, as 8x8 and 6x6 count them): 4x4
    # would give ~2,700 points, within the bound but not by the margin: 6x6, and it stays.
    assert widths[2:5] == [80, 106, 106]
    # 5,000 pixels: too few points at 6x6 to be a person (~130 at most), 2x2 from the next frame.
    assert widths[5:] == [106, 320] and seen[6][2]


def test_a_local_hypothesis_fitted_ahead_gives_the_same_pose_as_fitting_it_in_the_vote(body, boxing):
    """The fusion service fits the local hypothesis while the lookup works (Fusion.fit_local):
    the same final pose as the fit inside fuse, for another frame's fit refused."""
    from depthpose.tracker.tracker import DatabaseLookup, FeatureExtractor, Fusion

    extractor, lookup = FeatureExtractor(), DatabaseLookup(body, None)
    plain, ahead = Fusion(body), Fusion(body)
    previous = None
    for k in range(4):
        features = extractor.extract(boxing.depth[k], boxing.intrinsics, boxing.background)
        start = lookup.hypothesis(features, None)
        if previous is None:
            estimate, previous = plain.fuse(features, None, start)
            ahead.fuse(features, None, start)
            continue
        local = ahead.fit_local(features, previous)
        a, carry_a = ahead.fuse(features, previous, start, local=local)
        b, carry_b = plain.fuse(features, previous, start)
        np.testing.assert_array_equal(a.joints, b.joints)
        assert a.winner == b.winner and a.timings_ms["local_opt"] > 0
        with pytest.raises(ValueError, match="other features or another previous pose"):
            ahead.fuse(features, carry_a, start, local=local)
        previous = carry_b
