"""The accuracy measures on hand-made cases: a known error gives the known number."""

import numpy as np
import pytest

from depthpose.bench.metrics import (
    VisibilityParams,
    end_effector_visibility,
    error_summary,
    feature_check,
    recovery_frames,
)
from depthpose.camera import SR4000
from depthpose.skeleton import JOINT_INDEX, N_JOINTS
from depthpose.tracker.evaluate import joint_errors


def test_error_summary_of_known_offsets():
    truth = np.zeros((4, N_JOINTS, 3))
    est = truth.copy()
    est[:, :, 0] = 0.03
    est[:, :, 1] = 0.04  # every joint 5 cm off ...
    est[1, JOINT_INDEX["HandLeft"]] = [0.3, 0.4, 0.0]  # ... but the left hand 50 cm in frame 1
    est[2] = np.nan  # no pose in frame 2
    est[3, :, 2] = 0.12  # 13 cm everywhere in frame 3
    s = error_summary(joint_errors(est, truth))
    frame1 = (19 * 50 + 500) / 20  # 72.5 mm
    assert s.frames == 4 and s.frames_without_pose == 1
    assert s.mean_mm == pytest.approx((50 + frame1 + 130) / 3)
    assert s.median_frame_mm == pytest.approx(frame1)
    assert s.per_joint_mm[JOINT_INDEX["HandLeft"]] == pytest.approx((50 + 500 + 130) / 3)
    assert s.per_joint_mm[JOINT_INDEX["Head"]] == pytest.approx((50 + 50 + 130) / 3)
    # within 10 cm: 20 joints of frame 0, 19 of frame 1; frame 2 (no pose) and 3 miss
    assert s.within_share == pytest.approx(39 / 80)
    assert (s.worst_frame, s.worst_frame_mm) == (3, pytest.approx(130))


def test_error_summary_counts_only_the_counted_frames_and_indexes_the_whole_run():
    errors = np.full((5, N_JOINTS), 0.02)
    errors[1] = 0.9  # a garbage frame, left out
    errors[3] = 0.2
    s = error_summary(errors, counted=np.array([True, False, True, True, True]))
    assert s.frames == 4 and s.mean_mm == pytest.approx((3 * 20 + 200) / 4)
    assert s.worst_frame == 3 and s.within_share == pytest.approx(0.75)
    assert error_summary(errors, within_m=0.5).within_share == pytest.approx(0.8)


def test_error_summary_without_any_pose_and_bad_input():
    s = error_summary(np.full((3, N_JOINTS), np.nan))
    assert s.frames_without_pose == 3 and np.isnan(s.mean_mm) and s.worst_frame == -1 and s.within_share == 0
    assert s.to_dict()["mean_mm"] is None  # standard JSON: no NaN
    with pytest.raises(ValueError, match="errors"):
        error_summary(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="counted"):
        error_summary(np.zeros((3, N_JOINTS)), counted=np.ones(2, bool))


# The five end effectors in the order of END_EFFECTORS: hands, feet, head.
_EE = np.array([[0.6, 0.3, 3.0], [-0.6, 0.3, 3.0], [0.2, -0.9, 3.0], [-0.2, -0.9, 3.0], [0.0, 0.7, 3.0]])


def _check(extrema, ee=_EE, visible=None):
    ee = np.asarray(ee)[None]
    visible = np.ones((1, 5), bool) if visible is None else np.asarray(visible)[None]
    return feature_check([np.asarray(extrema, dtype=float)], ee, visible)


def test_feature_check_matches_unlabelled_extrema_within_the_radius():
    found = _EE[[4, 2, 0, 3, 1]] + [0.0, 0.0, -0.15]  # any order, 15 cm in front
    c = _check(found)
    assert c.frames == 1 and c.hits == (1, 1, 1, 1, 1) and c.all_five == 1 and c.all_five_share == 1.0
    far = found.copy()
    far[2] = _EE[0] + [0.0, 0.25, 0.0]  # the left hand's extremum 25 cm off
    c = _check(far)
    assert c.hits == (0, 1, 1, 1, 1) and c.all_five == 0
    assert c.shares["HandLeft"] == 0.0 and c.shares["Head"] == 1.0


def test_feature_check_all_five_needs_a_one_to_one_match():
    ee = _EE.copy()
    ee[1] = ee[0] + [0.15, 0.0, 0.0]  # hands 15 cm apart (clasped)
    found = ee.copy()
    found[0] = (ee[0] + ee[1]) / 2  # one extremum between them hits both ...
    found[1] = [0.0, 0.0, 2.0]  # ... the other is elsewhere
    c = _check(found, ee=ee)
    assert c.hits == (1, 1, 1, 1, 1) and c.all_five == 0


def test_feature_check_counts_only_frames_with_all_five_visible():
    extrema = [_EE, _EE[:3], np.zeros((0, 3)), _EE]
    ee = np.repeat(_EE[None], 4, axis=0)
    visible = np.ones((4, 5), bool)
    visible[3, 4] = False  # the head hidden in frame 3
    c = feature_check(extrema, ee, visible)
    assert c.frames == 3  # frames 0, 1, 2
    assert c.hits == (3 - 1, 3 - 1, 3 - 1, 1, 1)  # frame 1: 3 extrema, frame 2: none
    assert c.all_five == 1 and c.to_dict()["all_five_share"] == pytest.approx(1 / 3, abs=1e-4)
    with pytest.raises(ValueError, match="visible"):
        feature_check(extrema, ee, visible[:2])


def _point_at(u: int, v: int, z: float) -> np.ndarray:
    """The camera-frame point that projects onto pixel (u, v) of the SR4000 at depth z."""
    return np.array([(SR4000.cx - u) / SR4000.fx * z, (SR4000.cy - v) / SR4000.fy * z, z])


def test_end_effector_visibility_on_a_box_before_a_wall():
    background = np.full(SR4000.shape, 4000, np.uint16)  # a wall at 4 m
    depth = background.copy()
    depth[40:100, 60:110] = 3000  # the body: a box at 3 m
    depth[70, 80] = 0  # one dropout on it
    joints = np.array(
        [
            _point_at(85, 50, 3.05),  # on the box, 5 cm behind its surface: visible
            _point_at(30, 50, 3.05),  # beside the box, before the wall: off the silhouette
            _point_at(85, 60, 3.40),  # behind the box: hidden by a nearer surface
            _point_at(80, 70, 3.02),  # on the dropout pixel: visible through its neighbours
            [0.0, 0.0, -1.0],  # behind the camera
            _point_at(300, 50, 3.0),  # outside the image
        ]
    )[None]
    visible = end_effector_visibility(depth[None], background, SR4000, joints)
    assert visible.tolist() == [[True, False, False, True, False, False]]
    strict = end_effector_visibility(depth[None], background, SR4000, joints, params=VisibilityParams(window_px=0))
    assert strict.tolist() == [[True, False, False, False, False, False]]
    # without a background every reading is the body: beside the box the wall is 95 cm behind the joint
    assert not end_effector_visibility(depth[None], None, SR4000, joints)[0, 1]
    with pytest.raises(ValueError, match="depth_mm"):
        end_effector_visibility(depth, background, SR4000, joints)
    with pytest.raises(ValueError, match="window_px"):
        VisibilityParams(window_px=-1)


def test_recovery_frames_counts_from_the_first_frame_after_the_loss():
    errors = np.array([0.05, 0.06, 0.9, 0.4, np.nan, 0.12, 0.07, 0.3])
    assert recovery_frames(errors, start=3, threshold_m=0.1) == 3  # frame 6
    assert recovery_frames(errors, start=3, threshold_m=0.13) == 2  # frame 5; NaN never counts
    assert recovery_frames(errors, start=0, threshold_m=0.1) == 0
    assert recovery_frames(errors, start=7, threshold_m=0.1) is None
    with pytest.raises(ValueError, match="start"):
        recovery_frames(errors, start=8)
