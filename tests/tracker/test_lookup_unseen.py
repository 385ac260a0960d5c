"""The lookup beyond the paper: end effectors that are no extremum, out of view, and what a
candidate must explain (coverage, dropped extrema, the silhouette)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from lookup_harness import make_db

from depthpose.body import load_body_model
from depthpose.geometry import rotvec_to_matrix
from depthpose.skeleton import END_EFFECTOR_INDEX, JOINT_INDEX, N_JOINTS
from depthpose.tracker.limbs import hanging_arm
from depthpose.tracker.lookup import (
    PAPER_LOOKUP,
    UNSEEN,
    LookupParams,
    candidate_labellings,
    extrema_coverage,
    lookup,
    score_candidates,
)

HAND_L, HAND_R, FOOT_L, FOOT_R, HEAD = range(5)  # positions in END_EFFECTORS


@pytest.fixture(scope="module")
def body(data_dir):
    return load_body_model(data_dir)


def normalised_joints(body, rotations) -> np.ndarray:
    """A pose of the body's rest joints in the database's normalised frame (root at the
    origin, facing -Z: the model's +Z turned about +Y by 180 degrees)."""
    rotations = rotations.copy()
    rotations[0] = np.diag([-1.0, 1.0, -1.0]) @ rotations[0]
    return body.joint_positions(np.zeros(3), rotations)


@pytest.fixture(scope="module")
def poses(body):
    """(3, 20, 3): arms hanging at the sides; the left arm held out to the side; the left arm
    raised forward."""
    hanging = np.tile(np.eye(3), (N_JOINTS, 1, 1))
    for side in ("Left", "Right"):
        hanging[[JOINT_INDEX[f"{p}{side}"] for p in ("Elbow", "Wrist", "Hand")]] = hanging_arm(body, side)
    out_to_side = hanging.copy()
    out_to_side[JOINT_INDEX["ElbowLeft"]] = rotvec_to_matrix([0.0, 0.0, np.radians(45)])
    out_to_side[JOINT_INDEX["WristLeft"]] = np.eye(3)
    forward = hanging.copy()
    forward[JOINT_INDEX["ElbowLeft"]] = rotvec_to_matrix([-np.radians(80), 0.0, 0.0])
    return np.stack([normalised_joints(body, r) for r in (hanging, out_to_side, forward)])


def test_a_hand_may_be_unseen_the_head_may_not(poses):
    ee = poses[0, END_EFFECTOR_INDEX]
    extrema = ee.copy()
    extrema[HAND_L] = poses[0, JOINT_INDEX["KneeLeft"]]  # no extremum at the left hand: one at a knee
    labels, _ = candidate_labellings(extrema, ee, params=LookupParams())
    labels = {tuple(int(i) for i in row) for row in labels}
    assert (UNSEEN, HAND_R, FOOT_L, FOOT_R, HEAD) in labels
    assert not any(row[HEAD] == UNSEEN for row in labels)
    assert all(sum(i == UNSEEN for i in row) <= 2 for row in labels)
    # The paper's set labels all five.
    paper, _ = candidate_labellings(extrema, ee, params=PAPER_LOOKUP)
    assert (paper >= 0).all()


def test_feet_out_of_view_are_unseen_in_every_labelling(poses):
    ee = poses[0, END_EFFECTOR_INDEX]
    out = np.array([False, False, True, True, False])
    for previous in (ee, None):
        labels, _ = candidate_labellings(ee, previous, params=LookupParams(), out_of_view=out)
        assert len(labels) and (labels[:, [FOOT_L, FOOT_R]] == UNSEEN).all()
        assert (labels[:, HEAD] >= 0).all()


def test_a_hand_against_the_body_is_found_without_its_extremum(poses):
    """The left hand hangs against the thigh: no extremum marks it, a spurious one sits on the
    left shoulder.  The paper's lookup must label that extremum as some end effector; left
    unseen, the hand is taken from the candidate that keeps it against the body."""
    db = make_db(poses)
    extrema = poses[0, END_EFFECTOR_INDEX].copy()
    extrema[HAND_L] = poses[0, JOINT_INDEX["ShoulderLeft"]] + [0.0, 0.05, 0.0]
    previous = poses[0, END_EFFECTOR_INDEX]
    ours = lookup(db, extrema, previous, poses[0], params=LookupParams(k=3), all_extrema=extrema)
    assert ours.index == 0 and ours.permutation[HAND_L] == UNSEEN
    # With the raised arms as the only choice, leaving the hand unseen costs more: it is away
    # from the body, so it should have been an extremum.
    away = make_db(poses[1:])
    unseen_cost = lookup(away, extrema, previous, None, params=LookupParams(k=2)).cost
    assert unseen_cost > lookup(db, extrema, previous, None, params=LookupParams(k=3)).cost


def test_coverage_and_dropped_extrema_match_a_reference(poses, body):
    db = make_db(poses)
    extrema = poses[0, END_EFFECTOR_INDEX] + np.array([0.0, 0.0, 0.03])
    spurious = np.array([[0.6, 0.2, 0.0]])  # off the body to the side
    all_extrema = np.concatenate([extrema, spurious])
    idx = np.array([[0, 1, 2]])
    labelled = extrema[None]
    seen = np.array([[False, True, True, True, True]])
    dropped = np.array([[True, False, False, False, False]])
    unseen_cost = np.where(seen, 0.0, 0.1)
    params = replace(LookupParams(), coverage_weight=1.0, dropped_weight=1.0)
    feat, _, cost = score_candidates(
        db,
        idx,
        labelled,
        None,
        temporal_weight=0.5,
        seen=seen,
        unseen_cost=unseen_cost,
        coverage_points=all_extrema,
        coverage_weight=params.coverage_weight,
        extrema=extrema,
        dropped=dropped,
        dropped_weight=params.dropped_weight,
    )
    for c, i in enumerate(idx[0]):
        joints = db.joints[i].astype(np.float64)
        distances = np.linalg.norm(db.features[i].reshape(5, 3) - extrema, axis=1)
        hand_away = _distance_to_other_bones(joints, JOINT_INDEX["HandLeft"]) > 0.15
        want = (
            distances[1:].sum()
            + 0.1 * (4.0 if hand_away else 1.0)
            + min(max(_bone_distance(joints, extrema[0]) - 0.06, 0.0), 0.3)
        ) / 5
        assert feat[0, c] == pytest.approx(want, abs=1e-9)
        if np.isfinite(cost[0, c]):
            assert cost[0, c] == pytest.approx(want + extrema_coverage(joints, all_extrema), abs=1e-9)
    assert np.isfinite(cost).any() and np.nanmin(cost) == cost[np.isfinite(cost)].min()


def _segment_distance(p, a, b):
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-300), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


def _bone_distance(joints, point):
    from depthpose.skeleton import BONES

    return min(_segment_distance(point, joints[p], joints[c]) for p, c in BONES)


def _distance_to_other_bones(joints, effector):
    from depthpose.skeleton import BONES

    own = {JOINT_INDEX[f"{p}Left"] for p in ("Shoulder", "Elbow", "Wrist", "Hand")}
    return min(_segment_distance(joints[effector], joints[p], joints[c]) for p, c in BONES if c not in own)
