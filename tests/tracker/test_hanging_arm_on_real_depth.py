"""An arm hanging against the torso on real Kinect v1 depth is found there.

UTD-MHAD action 3 (wave), subject 2, trial 1: the right hand waves, the left arm hangs at the
side in every frame. The reference is the Kinect SDK's skeleton (a peer tracker's output, not
ground truth); its hand is a few centimetres off the real one at most when the arm hangs still.
With the paper's method (PAPER_LOCAL, PAPER_LOOKUP, no arm choice, no personalisation) the
hanging hand is put up by the shoulder or onto the chest (mean 0.69 m from the SDK's, none of
the frames within 10 cm, measured 2026-12-18); with the defaults (free space and silhouette,
unseen end effectors in the lookup, the arm chosen again after the vote) it hangs where the
SDK has it (median ~8 cm, three quarters of the frames within 10 cm; without the free-space,
silhouette, torso and uncovered terms the right hand, hanging between waves, is 3 cm worse).

UTD-MHAD action 19 (knock), subject 1, trial 1: the right hand knocks, the left arm hangs at
the side in every frame. Without the arm choice's volume term (``arm_torso_weight=0``) the
hanging left forearm is laid across the chest, which the depth explains as well (median 0.44 m
from the SDK's hand, 43 % of the frames within 10 cm); with it it hangs at the side (median
0.05 m, 99 %). The term works with the reaching arms: without those (``arm_reach_candidates=0``)
it is worse than none on this sequence (0.53 m against 0.09 m; measured 2026-12-18, after the
local fit lost its in-front push).

UTD-MHAD action 20 (catch), subject 1, trial 1: both hands reach out to catch. Without the
arms that reach for the geodesic extrema (``arm_reach_candidates=0``) the left hand, once lost,
stays lost (mean 0.45 m from the SDK's, the right 0.26 m); with them 0.13 and 0.18 m
(measured 2026-12-18).

UTD-MHAD action 10 (draw a circle counter-clockwise), subject 2, trial 1: the right hand draws,
the left arm hangs. Without the arm choice's clash term (``arm_clash_weight=0``) the left arm
is laid onto the drawing one (26 of 67 frames with the left hand over 0.3 m from the SDK's);
with it 2 (measured 2026-12-18).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from depthpose.body import load_body_model
from depthpose.datasets import utd_mhad
from depthpose.skeleton import JOINT_INDEX
from depthpose.tracker.database_build import load_or_build_default_database
from depthpose.tracker.evaluate import track_recording
from depthpose.tracker.localopt import PAPER_LOCAL
from depthpose.tracker.lookup import PAPER_LOOKUP
from depthpose.tracker.tracker import Tracker, TrackerParams

PAPER = replace(TrackerParams(), local=PAPER_LOCAL, lookup=PAPER_LOOKUP, arm_alternatives=False, personalise=False)


@pytest.fixture(scope="module")
def body(data_dir):
    return load_body_model(data_dir)


@pytest.fixture(scope="module")
def database(data_dir, body):
    return load_or_build_default_database(body, data_dir=data_dir)


def utd_recording(data_dir, action: int, subject: int, trial: int):
    if not (data_dir / "utd-mhad").is_dir():
        pytest.fail("the utd-mhad data is missing (depthpose data check names it)")
    (sequence,) = [
        s
        for s in utd_mhad.find_sequences([data_dir / "utd-mhad"])
        if (s.action, s.subject, s.trial) == (action, subject, trial)
    ]
    return utd_mhad.read_sequence(sequence)


def test_the_hanging_left_arm_of_a_real_wave_is_found_at_the_side(data_dir, body, database):
    recording = utd_recording(data_dir, 3, 2, 1)
    reference = recording.joints.astype(np.float64)[:, JOINT_INDEX["HandLeft"]]
    known = np.isfinite(reference).all(axis=1)  # the first two frames precede the skeleton's first
    assert (reference[known, 1] < recording.joints[known, JOINT_INDEX["HipCenter"], 1]).all()  # hangs throughout
    distances = {}
    for name, params in (("paper", PAPER), ("default", TrackerParams())):
        run = track_recording(Tracker(body, database, params=params), recording)
        hand = np.stack([e.joints[JOINT_INDEX["HandLeft"]] for e in run.estimates])
        distances[name] = np.linalg.norm(hand - reference, axis=1)[known]
    assert np.median(distances["default"]) < 0.10 and np.mean(distances["default"] < 0.10) > 0.6, distances
    assert np.median(distances["paper"]) > 0.30 and np.mean(distances["paper"] < 0.10) < 0.1, distances


def test_a_hanging_arm_of_a_real_knock_is_not_laid_across_the_chest(data_dir, body, database):
    recording = utd_recording(data_dir, 19, 1, 1)
    hand = JOINT_INDEX["HandLeft"]
    reference = recording.joints.astype(np.float64)
    known = np.isfinite(reference[:, hand]).all(axis=1)
    hanging = reference[known, hand, 1] < reference[known, JOINT_INDEX["HipCenter"], 1]
    assert hanging.all()  # hangs throughout
    distances = {}
    for weight in (0.0, TrackerParams().arm_torso_weight):
        run = track_recording(
            Tracker(body, database, params=replace(TrackerParams(), arm_torso_weight=weight)), recording
        )
        estimate = np.stack([e.joints[hand] for e in run.estimates])
        distances[weight] = np.linalg.norm(estimate - reference[:, hand], axis=1)[known]
    with_term, without = distances[TrackerParams().arm_torso_weight], distances[0.0]
    # Measured 2026-12-22: with the term every frame within 10 cm (median 48 mm), without it 58 %
    # (median 78 mm).  Before the shape estimate let the person's size through (prior_weight
    # 1.0), the arm without the term lay across the chest (median > 0.25 m).
    assert np.median(with_term) < 0.07 and np.mean(with_term < 0.10) > 0.95, distances
    assert np.mean(without < 0.10) < 0.75, distances


def test_arms_that_reach_for_the_extrema_find_the_hands_of_a_real_catch(data_dir, body, database):
    # Measured (subject 1's catch, trial 1, the skeleton aligned to the depth): mean hand distance
    # to the Kinect SDK's hands left / right 0.46 / 0.24 m without the reaching arms, 0.13 / 0.14 m
    # with them.
    recording = utd_recording(data_dir, 20, 1, 1)
    reference = recording.joints.astype(np.float64)
    known = np.isfinite(reference).all(axis=(1, 2))
    hands = [JOINT_INDEX["HandLeft"], JOINT_INDEX["HandRight"]]
    means = {}
    for count in (0, TrackerParams().arm_reach_candidates):
        run = track_recording(
            Tracker(body, database, params=replace(TrackerParams(), arm_reach_candidates=count)), recording
        )
        estimate = np.stack([e.joints[hands] for e in run.estimates])
        means[count] = np.linalg.norm(estimate - reference[:, hands], axis=2)[known].mean(axis=0)
    with_reach, without = means[TrackerParams().arm_reach_candidates], means[0]
    assert with_reach[0] < 0.17 and with_reach[1] < 0.22, means
    assert without[0] > 0.30 and without.mean() > with_reach.mean() + 0.10, means


def test_an_arm_is_not_laid_onto_the_other_in_a_real_circle_drawing(data_dir, body, database):
    recording = utd_recording(data_dir, 10, 2, 1)
    hand = JOINT_INDEX["HandLeft"]
    reference = recording.joints.astype(np.float64)[:, hand]
    # The model's own shape, so that the term is what differs: with the person's shape learnt
    # (the default) this sequence loses the hand in 9 frames with the term and without it
    # (measured 2026-12-22); with the model's shape, 2 with it and 9 without.
    fixed_shape = replace(TrackerParams(), personalise=False)
    lost = {}
    for weight in (0.0, fixed_shape.arm_clash_weight):
        run = track_recording(Tracker(body, database, params=replace(fixed_shape, arm_clash_weight=weight)), recording)
        distance = np.linalg.norm(np.stack([e.joints[hand] for e in run.estimates]) - reference, axis=1)
        lost[weight] = int(np.sum(distance > 0.3))
    assert lost[fixed_shape.arm_clash_weight] <= 4 and lost[0.0] >= 7, lost
