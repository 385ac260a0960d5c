"""Database lookup from unlabelled extrema: permutation rules and candidate choice (Sect. 3.3)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import numpy.testing as npt
import pytest
from lookup_harness import make_db
from scipy.spatial import cKDTree

from depthpose.skeleton import END_EFFECTOR_INDEX, N_JOINTS
from depthpose.tracker.lookup import (
    ALL_PERMUTATIONS,
    PAPER_LOOKUP,
    candidate_permutations,
    lookup,
    nearest_poses,
)
from depthpose.tracker.sampling import pose_distance

# End effectors of a person standing with the feet apart, in the normalised frame (root at
# the origin, facing -Z, the body's left at -X): left hand, right hand, left foot, right foot,
# head; all pairwise more than 0.5 m apart.
STANDING = np.array([[-0.7, 0.3, 0.0], [0.7, 0.3, 0.0], [-0.35, -0.9, -0.1], [0.35, -0.9, -0.1], [0.0, 0.65, 0.0]])


def rows(perms):
    return {tuple(int(i) for i in p) for p in perms}


def feet_rule(lowest_a, lowest_b):
    """The 12 permutations with the two given extrema as the feet, by brute force."""
    return {tuple(int(i) for i in p) for p in ALL_PERMUTATIONS if {p[2], p[3]} == {lowest_a, lowest_b}}


# --- the permutation set S --------------------------------------------------------------


def test_half_metre_rule_keeps_only_the_consistent_labelling():
    order = np.array([3, 0, 4, 1, 2])  # extremum i is end effector order[i]
    extrema = np.empty((5, 3))
    extrema[np.arange(5)] = STANDING[order] + 0.05
    perms, augmented = candidate_permutations(extrema, STANDING)
    assert rows(perms) == {tuple(int(i) for i in np.argsort(order))}
    assert not augmented
    npt.assert_allclose(extrema[perms[0]], STANDING + 0.05)


def test_half_metre_rule_keeps_both_labellings_of_close_hands():
    prev = STANDING.copy()
    prev[0] = [-0.1, 0.1, -0.3]  # hands together in front of the belly
    prev[1] = [0.1, 0.1, -0.3]
    extrema = prev.copy()
    perms, augmented = candidate_permutations(extrema, prev)
    assert rows(perms) == {(0, 1, 2, 3, 4), (1, 0, 2, 3, 4)}
    assert not augmented


def test_half_metre_rule_is_a_strict_radius():
    extrema = STANDING.copy()
    extrema[4, 1] += 0.49  # head 0.49 m up: still within 0.5 m
    assert rows(candidate_permutations(extrema, STANDING)[0]) == {(0, 1, 2, 3, 4)}
    extrema[4, 1] += 0.02  # 0.51 m: no labelling keeps it
    perms, augmented = candidate_permutations(extrema, STANDING)
    assert augmented and rows(perms) == feet_rule(2, 3)


def test_feet_rule_takes_the_two_lowest_extrema_in_both_orders():
    extrema = np.array(
        [[0.0, 0.6, 0.0], [0.3, -0.9, 0.0], [-0.6, 0.2, 0.0], [0.5, 0.1, 0.0], [-0.2, -0.7, 0.2]]
    )  # lowest: 1, then 4
    perms, augmented = candidate_permutations(extrema, None)
    assert augmented and len(perms) == 12
    assert rows(perms) == feet_rule(1, 4)
    feet = {tuple(p[[2, 3]]) for p in perms}
    assert feet == {(1, 4), (4, 1)}


def test_without_previous_frame_feet_rule_by_default_or_all_labellings():
    perms, augmented = candidate_permutations(STANDING, None)
    assert augmented and rows(perms) == feet_rule(2, 3)
    perms, augmented = candidate_permutations(STANDING, None, params=replace(PAPER_LOOKUP, without_previous="all"))
    assert len(rows(perms)) == 120 and not augmented


def test_augmentation_triggers_on_a_jump():
    # A hand jumps 0.8 m (a fast swing, or the extremum moved to another body part).
    extrema = STANDING.copy()
    extrema[1] = [0.3, 1.0, -0.3]
    perms, augmented = candidate_permutations(extrema, STANDING)
    assert augmented and rows(perms) == feet_rule(2, 3)


def test_large_moves_within_radius_keep_the_labelling_without_augmentation():
    extrema = STANDING.copy()
    extrema[:2, 1] += 0.45  # both hands 0.45 m up: within 0.5 m
    perms, augmented = candidate_permutations(extrema, STANDING)
    assert not augmented and rows(perms) == {(0, 1, 2, 3, 4)}


def test_bad_extrema_are_rejected():
    with pytest.raises(ValueError, match="`extrema`"):
        candidate_permutations(np.zeros((4, 3)), None)
    with pytest.raises(ValueError, match="`prev_end_effectors`"):
        candidate_permutations(STANDING, np.full((5, 3), np.nan))


# --- candidate choice -------------------------------------------------------------------


@pytest.fixture(scope="module")
def random_db():
    rng = np.random.default_rng(0)
    joints = rng.normal(scale=0.5, size=(3000, N_JOINTS, 3))
    joints[:, 0] = 0.0
    return make_db(joints)


def test_pose_is_found_from_its_shuffled_end_effectors(random_db):
    rng = np.random.default_rng(1)
    for index in rng.integers(len(random_db), size=20):
        ee = random_db.joints[index, END_EFFECTOR_INDEX].astype(float)
        shuffle = rng.permutation(5)
        extrema = ee[shuffle]  # extremum i is end effector shuffle[i]
        result = lookup(random_db, extrema, None, None, params=replace(PAPER_LOOKUP, without_previous="all"))
        assert result.index == index
        assert result.feature_distance == pytest.approx(0.0, abs=1e-6)
        npt.assert_array_equal(shuffle[result.permutation], np.arange(5))
        npt.assert_allclose(result.end_effectors, ee)
        assert result.n_permutations == 120 and result.n_candidates <= 1200
        assert np.isnan(result.pose_distance)


def test_lookup_equals_brute_force_over_all_poses(random_db):
    """With K = all poses the lookup is the exact minimiser over S x database."""
    rng = np.random.default_rng(2)
    params = replace(PAPER_LOOKUP, k=len(random_db))
    db = random_db
    for _ in range(3):
        a, b = rng.integers(len(db), size=2)
        prev_joints = db.joints[a].astype(float)
        prev_ee = prev_joints[END_EFFECTOR_INDEX]
        extrema = db.joints[b, END_EFFECTOR_INDEX] + rng.normal(scale=0.2, size=(5, 3))
        perms, _ = candidate_permutations(extrema, prev_ee, params=params)
        feat = np.array(
            [
                [np.linalg.norm(db.features[i].reshape(5, 3) - extrema[p], axis=1).mean() for i in range(len(db))]
                for p in perms
            ]
        )
        cost = feat + 0.5 * pose_distance(db.joints, prev_joints)[None]
        result = lookup(db, extrema, prev_ee, prev_joints, params=params)
        assert result.cost == pytest.approx(cost.min(), rel=1e-6)
        assert result.index == np.unravel_index(np.argmin(cost), cost.shape)[1]


def test_temporal_term_breaks_a_tie_on_features():
    # Two poses with identical end effectors; the elbows differ by 0.4 m.
    base = np.zeros((N_JOINTS, 3))
    base[END_EFFECTOR_INDEX] = STANDING
    far, near = base.copy(), base.copy()
    far[[5, 9], 1] += 0.4
    prev = base.copy()
    prev[[5, 9], 1] += 0.05
    for order in ([far, near], [near, far]):
        db = make_db(np.stack(order))
        result = lookup(db, STANDING, STANDING, prev, params=PAPER_LOOKUP)
        assert np.allclose(result.joints, near)
        assert result.feature_distance == pytest.approx(0.0, abs=1e-7)
        assert result.cost == pytest.approx(0.5 * pose_distance(near, prev), rel=1e-5)


def test_temporal_weight_trades_features_against_continuity():
    base = np.zeros((N_JOINTS, 3))
    base[END_EFFECTOR_INDEX] = STANDING
    exact, smooth = base.copy(), base.copy()
    smooth[END_EFFECTOR_INDEX] += [0.0, 0.02, 0.0]  # features 2 cm off
    inner = np.setdiff1d(np.arange(1, N_JOINTS), END_EFFECTOR_INDEX)
    exact[inner] += [0.0, 0.0, 0.1]  # but 7.5 cm (mean) from the previous pose
    db = make_db(np.stack([exact, smooth]))
    prev = smooth.copy()
    assert lookup(db, STANDING, STANDING, prev, params=PAPER_LOOKUP).index == 1
    assert lookup(db, STANDING, STANDING, prev, params=replace(PAPER_LOOKUP, temporal_weight=0.1)).index == 0
    assert lookup(db, STANDING, STANDING, None, params=PAPER_LOOKUP).index == 0


def test_pruning_gives_the_result_of_scoring_all_k_nearest(random_db):
    """The bound on the 15-D distance drops only candidates that cannot win."""
    db = random_db
    rng = np.random.default_rng(3)
    for trial in range(20):
        a, b = rng.integers(len(db), size=2)
        prev_joints = db.joints[a].astype(float) if trial % 2 else None
        prev_ee = db.joints[a, END_EFFECTOR_INDEX] if trial % 4 < 2 else None
        extrema = db.joints[b, END_EFFECTOR_INDEX] + rng.normal(scale=0.1, size=(5, 3))
        perms, _ = candidate_permutations(extrema, prev_ee)
        _, idx = cKDTree(db.features).query(extrema[perms].reshape(-1, 15), k=10)
        feat = np.linalg.norm(db.features[idx].reshape(len(perms), 10, 5, 3) - extrema[perms][:, None], axis=-1).mean(
            axis=-1
        )
        cost = feat if prev_joints is None else feat + 0.5 * pose_distance(db.joints[idx], prev_joints)
        p, j = np.unravel_index(np.argmin(cost), cost.shape)
        result = lookup(db, extrema, prev_ee, prev_joints, params=PAPER_LOOKUP)
        assert result.index == idx[p, j]
        npt.assert_array_equal(result.permutation, perms[p])
        assert result.cost == pytest.approx(cost[p, j], rel=1e-9)
        assert 10 <= result.n_candidates <= 10 * len(perms)


def test_k_larger_than_database_is_capped():
    db = make_db(np.zeros((3, N_JOINTS, 3)))
    result = lookup(db, STANDING, None, None, params=replace(PAPER_LOOKUP, k=10))
    assert result.index in (0, 1, 2) and 3 <= result.n_candidates <= 3 * result.n_permutations


def test_candidate_scores_match_reference(random_db):
    from depthpose.tracker.lookup import score_candidates, score_candidates_reference

    rng = np.random.default_rng(4)
    idx = rng.integers(len(random_db) + 1, size=(7, 12))  # len(db) marks pruned ones
    idx[0, 0] = len(random_db)
    labelled = rng.normal(size=(7, 5, 3))
    for prev in (None, rng.normal(size=(N_JOINTS, 3))):
        fast = score_candidates(random_db, idx, labelled, prev, temporal_weight=0.5)
        slow = score_candidates_reference(random_db, idx, labelled, prev, temporal_weight=0.5)
        for a, b in zip(fast, slow):
            npt.assert_allclose(a, b, rtol=1e-6)
        assert np.isinf(fast[2][0, 0])


def test_nearest_poses_answer_as_the_kd_tree(random_db):
    """The exhaustive scan against scipy's kd-tree (the reference), near and far, bounded or not."""
    db = random_db
    rng = np.random.default_rng(5)
    near = db.features[rng.integers(len(db), size=20)] + rng.normal(scale=0.05, size=(20, 15))
    far = rng.normal(scale=1.5, size=(20, 15))
    queries = np.concatenate([near, far])
    for k, bound in [(10, np.inf), (10, 2.0), (1, 1.0), (37, 3.0), (len(db), np.inf)]:
        dist, idx = nearest_poses(db, queries, k=k, distance_upper_bound=bound)
        want_dist, want_idx = cKDTree(db.features).query(queries, k=k, distance_upper_bound=bound)
        want_dist, want_idx = want_dist.reshape(len(queries), k), want_idx.reshape(len(queries), k)
        npt.assert_array_equal(idx, want_idx)
        npt.assert_array_equal(np.isinf(dist), np.isinf(want_dist))
        found = np.isfinite(want_dist)
        npt.assert_allclose(dist[found], want_dist[found], rtol=1e-12)
        if bound == 2.0:
            assert 0 < found.mean() < 1  # the bound cut some rows short
    with pytest.raises(ValueError, match="`queries`"):
        nearest_poses(db, np.zeros((2, 14)), k=3)
    with pytest.raises(ValueError, match="`k`"):
        nearest_poses(db, queries, k=0)
    with pytest.raises(ValueError, match="distance_upper_bound"):
        nearest_poses(db, queries, k=3, distance_upper_bound=-1.0)
