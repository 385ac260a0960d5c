"""Accuracy of the hybrid tracker on held-out motions (paper Sect. 4, Fig. 5).

Simulated SR4000 clips whose motions are not in the default database: the hybrid must
stay within 60 mm mean joint error and beat both of its halves.  The full evaluation
(more sequences, actors, cameras, noise) is ``depthpose bench accuracy``.
"""

import numpy as np
import pytest

from depthpose.body import load_body_model
from depthpose.camera import SR4000
from depthpose.motion.files import load_motion
from depthpose.sim.sensor import sensor_preset
from depthpose.sim.simulate import simulate_clip
from depthpose.tracker.database_build import EVALUATION_CLIPS, load_or_build_default_database
from depthpose.tracker.evaluate import track_recording
from depthpose.tracker.tracker import Tracker

CLIPS = EVALUATION_CLIPS  # every held-out clip, its first 3 seconds


@pytest.fixture(scope="module")
def setup(data_dir):
    body = load_body_model(data_dir)
    database = load_or_build_default_database(body, data_dir=data_dir)
    assert set(CLIPS) <= set(EVALUATION_CLIPS) and not set(CLIPS) & set(database.clips)
    recordings = []
    for clip in CLIPS:
        motion = load_motion(clip, body.rest_joints, data_dir=data_dir, fps=30).slice_time(0.0, 3.0)
        recordings.append(simulate_clip(motion, body, SR4000, sensor_preset("sr4000"), seed=1))
    return body, database, recordings


def test_hybrid_is_within_60_mm_and_beats_local_and_database_alone(setup):
    body, database, recordings = setup
    mean = {}
    for mode in ("hybrid", "local", "db"):
        errors = [track_recording(Tracker(body, database, mode=mode), rec).errors for rec in recordings]
        mean[mode] = 1000 * float(np.nanmean(np.concatenate(errors)))
    print(f"mean joint error (mm): {mean}")
    assert mean["hybrid"] <= 60.0, mean
    assert mean["hybrid"] < mean["local"] and mean["hybrid"] < mean["db"], mean
