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


def test_the_hanging_left_arm_of_a_real_wave_is_found_at_the_side(data_dir):
    if not (data_dir / "utd-mhad").is_dir():
        pytest.fail("the utd-mhad data is missing (depthpose data check names it)")
    (sequence,) = [
        s for s in utd_mhad.find_sequences([data_dir / "utd-mhad"]) if (s.action, s.subject, s.trial) == (3, 2, 1)
    ]
    recording = utd_mhad.read_sequence(sequence)
    reference = recording.joints.astype(np.float64)[:, JOINT_INDEX["HandLeft"]]
    assert (reference[:, 1] < recording.joints[:, JOINT_INDEX["HipCenter"], 1]).all()  # hangs throughout
    body = load_body_model(data_dir)
    database = load_or_build_default_database(body, data_dir=data_dir)
    distances = {}
    for name, params in (("paper", PAPER), ("default", TrackerParams())):
        run = track_recording(Tracker(body, database, params=params), recording)
        hand = np.stack([e.joints[JOINT_INDEX["HandLeft"]] for e in run.estimates])
        distances[name] = np.linalg.norm(hand - reference, axis=1)
    assert np.median(distances["default"]) < 0.10 and np.mean(distances["default"] < 0.10) > 0.6, distances
    assert np.median(distances["paper"]) > 0.30 and np.mean(distances["paper"] < 0.10) < 0.1, distances
