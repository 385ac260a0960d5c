"""Several people in front of one camera (depthpose.tracker.multi): ids kept through a crossing,
events in order, a person hidden behind another for a second keeps the id and is back at once, a
person who leaves and comes back gets a new id, the nearest tracked.

The scenes are the simulator's with several actors (issue 13), the two-person sequences of the
accuracy suite (depthpose.bench.suite.PEOPLE_SUITE): one room, one sensor pass per frame, ground
truth per person.
"""

from __future__ import annotations

import numpy as np
import pytest

from depthpose.bench.accuracy import load_meshes
from depthpose.bench.metrics import recovery_frames
from depthpose.bench.people import hidden_stretch, match_people
from depthpose.bench.suite import PEOPLE_SUITE, simulate_sequence
from depthpose.body import load_body_model
from depthpose.tracker.database_build import load_or_build_default_database
from depthpose.tracker.evaluate import track_recording
from depthpose.tracker.multi import EVENTS, MultiParams, MultiTracker
from depthpose.tracker.tracker import Tracker

SEQUENCES = {s.name: s for s in PEOPLE_SUITE}


@pytest.fixture(scope="module")
def tracking(data_dir):
    body = load_body_model(data_dir)
    return body, load_or_build_default_database(body, data_dir=data_dir)


@pytest.fixture(scope="module")
def crossing(tracking, data_dir):
    """Person 0 (female1605, 1.59 m) walks across the view 4.2 m away, person 1 (base, 1.88 m) punches
    2.8 m away: 0 passes behind 1, hidden for a third of a second. The recording, and each alone
    (the same noise without the other)."""
    spec = SEQUENCES["people-crossing"]
    meshes = load_meshes([spec], body=tracking[0], data_dir=data_dir)
    together = simulate_sequence(spec, meshes, data_dir=data_dir)
    return together, [simulate_sequence(spec.alone(k), meshes, data_dir=data_dir) for k in range(2)]


def _tracked(frame) -> list[tuple[int, np.ndarray]]:
    return [(p.id, p.estimate.joints) for p in frame.tracked]


def test_two_people_crossing_keep_their_ids_and_are_tracked_as_well_as_alone(tracking, crossing):
    body, database = tracking
    rec, alone = crossing
    tracker = MultiTracker(body, database)
    errors = np.full(rec.people_joints.shape[:3], np.nan)
    ids = np.zeros(rec.people_joints.shape[:2], dtype=int)
    events, hidden = [], 0
    for frame in rec:
        result = tracker.track(frame.depth, rec.intrinsics, rec.background, t=frame.timestamp)
        events += [(frame.index, *e) for e in result.events]
        assert [EVENTS.index(kind) for kind, _ in result.events] == sorted(
            EVENTS.index(kind) for kind, _ in result.events
        )
        hidden += len(result.tracked) < 2
        errors[frame.index], ids[frame.index] = match_people(_tracked(result), rec.people_joints[frame.index])
    assert events[:4] == [(0, "appeared", 1), (0, "appeared", 2), (0, "tracked", 1), (0, "tracked", 2)]
    assert not [e for e in events[4:] if e[1] in ("appeared", "lost")]  # no id lost or new
    assert [set(ids[:, k]) - {0} for k in range(2)] == [{2}, {1}]  # the nearer, person 1, first
    assert 5 <= hidden <= 20  # person 0 hidden behind 1 for a while (measured: 14 of 84 frames)
    together_mm = [1000 * float(np.nanmean(errors[:, k])) for k in range(2)]
    alone_mm = [1000 * float(np.nanmean(track_recording(Tracker(body, database), r).errors)) for r in alone]
    print(f"mean joint error (mm), tracked together: {together_mm}, alone: {alone_mm}")
    for k in range(2):  # measured: 200 against 178 alone, 60 against 60
        assert together_mm[k] <= 1.2 * alone_mm[k], (together_mm, alone_mm)


def test_a_person_who_leaves_and_comes_back_gets_a_new_id_and_only_the_nearest_is_tracked(tracking, crossing):
    """Person 1 steps out of view for 2 s (frames 10-69: the recording of person 0 alone, the same
    noise) and comes back."""
    body, database = tracking
    rec, (walker_alone, _) = crossing
    tracker = MultiTracker(body, database, params=MultiParams(max_people=1))
    away = range(10, 10 + 60)  # last seen in frame 9
    seen: list[tuple[int, list[int], list[int]]] = []
    events = []
    for k in range(80):
        depth = walker_alone.depth[k] if k in away else rec.depth[k]
        frame = tracker.track(depth, rec.intrinsics, rec.background, t=k / 30)
        events += [(k, *e) for e in frame.events]
        seen.append((k, [p.id for p in frame.people if p.person is not None], [p.id for p in frame.tracked]))
    assert seen[0][1:] == ([1, 2], [1])  # both seen, the nearer (person 1) tracked alone
    assert (0, "untracked", 2) not in events and (0, "tracked", 2) not in events
    assert (10, "tracked", 2) in events  # person 1 gone: the walker is the nearest now
    lost = [k for k, kind, pid in events if kind == "lost"]
    assert lost and lost[0] == 9 + 45 + 1 and [pid for _, kind, pid in events if kind == "lost"] == [1]
    assert (70, "appeared", 3) in events  # back: a new id, never 1 again
    assert all(1 not in ids for k, ids, _ in seen if k >= 70)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="max_people"):
        MultiParams(max_people=0)
    with pytest.raises(ValueError, match="max_people"):
        MultiParams(max_people=7)


def test_a_person_hidden_for_a_second_keeps_their_id_and_is_back_within_10_frames(tracking, data_dir):
    """Person 1 (base, 1.88 m) sidesteps across 2.7 m away in front of person 0 (proxy741, 1.55 m, 4.2 m
    away), who is out of sight for about a second: the id stays, nobody is new, and within 10 frames
    of being half in sight again the pose is under 10 cm (measured: unseen for 31 frames, back under
    10 cm 4 frames after)."""
    body, database = tracking
    spec = SEQUENCES["people-occlusion"]
    rec = simulate_sequence(spec, load_meshes([spec], body=body, data_dir=data_dir), data_dir=data_dir)
    tracker = MultiTracker(body, database)
    events, errors, unseen = [], [], 0
    for frame in rec:
        result = tracker.track(frame.depth, rec.intrinsics, rec.background, t=frame.timestamp)
        events += result.events
        error, _ = match_people(_tracked(result), rec.people_joints[frame.index])
        errors.append(np.nanmean(error[0]) if np.isfinite(error[0]).any() else np.nan)
        unseen += 2 in [p.id for p in result.people if p.person is None]  # person 0 kept while unseen
    assert events == [("appeared", 1), ("appeared", 2), ("tracked", 1), ("tracked", 2)]
    assert unseen >= 25
    stretch = hidden_stretch(rec.people_visible[:, 0])
    assert stretch is not None and stretch[1] - stretch[0] >= 30  # under half in sight for over a second
    back = recovery_frames(np.array(errors), start=stretch[1])
    assert back is not None and back <= 10, errors[stretch[1] :]
