"""Several people in front of one camera (depthpose.tracker.multi): ids kept through a crossing,
events in order, a person who leaves and comes back gets a new id, the nearest tracked."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from depthpose.body import load_body_model
from depthpose.camera import camera_preset
from depthpose.motion.files import load_motion
from depthpose.sim.scene import Scene
from depthpose.sim.sensor import sensor_preset
from depthpose.sim.simulate import Placement, simulate_clip
from depthpose.tracker.database_build import load_or_build_default_database
from depthpose.tracker.evaluate import joint_errors, track_recording
from depthpose.tracker.multi import EVENTS, MultiParams, MultiTracker
from depthpose.tracker.tracker import Tracker

CAMERA = camera_preset("kinect-half")
SCENE = Scene(floor_y=-1.0, wall_z=6.5)


def together(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Two renders of the same room: the nearer reading per pixel (0 = none read)."""
    return np.where(a == 0, b, np.where(b == 0, a, np.minimum(a, b)))


@pytest.fixture(scope="module")
def crossing(data_dir):
    """A walks across the view 4.2 m away (02_01 turned 90 degrees, female1605), B punches 2.8 m
    away (02_05, the base mesh): A passes behind B, hidden for a third of a second."""
    body = load_body_model(data_dir)
    database = load_or_build_default_database(body, data_dir=data_dir)
    a_actor, b_actor = load_body_model(data_dir, "female1605"), load_body_model(data_dir, "base")
    walk = load_motion("02_01", a_actor.rest_joints, data_dir=data_dir, fps=30)
    punch = load_motion("02_05", b_actor.rest_joints, data_dir=data_dir, fps=30).slice_time(0.0, walk.duration)
    sensor = sensor_preset("kinect-half")
    a = simulate_clip(walk, a_actor, CAMERA, sensor, scene=SCENE, placement=Placement(4.2, turn_deg=90), seed=1)
    b = simulate_clip(punch, b_actor, CAMERA, sensor, scene=SCENE, placement=Placement(2.8, lateral_m=0.1), seed=2)
    n = min(len(a), len(b))
    a, b = (dataclasses.replace(r, depth=r.depth[:n], timestamps=r.timestamps[:n], joints=r.joints[:n]) for r in (a, b))
    return body, database, a, b


def test_two_people_crossing_keep_their_ids_and_are_tracked_as_well_as_alone(crossing):
    body, database, a, b = crossing
    tracker = MultiTracker(body, database)
    ids: dict[str, set[int]] = {"a": set(), "b": set()}
    errors: dict[str, list[float]] = {"a": [], "b": []}
    events, hidden = [], 0
    for k in range(len(a)):
        frame = tracker.track(together(a.depth[k], b.depth[k]), CAMERA, a.background, t=k / 30)
        events += [(k, *e) for e in frame.events]
        assert [EVENTS.index(kind) for kind, _ in frame.events] == sorted(
            EVENTS.index(kind) for kind, _ in frame.events
        )
        hidden += len(frame.tracked) < 2
        for p in frame.tracked:
            to = {
                name: float(np.nanmean(joint_errors(p.estimate.joints, r.joints[k])))
                for name, r in (("a", a), ("b", b))
            }
            who = min(to, key=to.get)
            ids[who].add(p.id)
            errors[who].append(to[who])
    assert events[:4] == [(0, "appeared", 1), (0, "appeared", 2), (0, "tracked", 1), (0, "tracked", 2)]
    assert not [e for e in events[4:] if e[1] in ("appeared", "lost")]  # no id lost or new
    assert ids == {"b": {1}, "a": {2}}  # the nearer, B, first
    assert 5 <= hidden <= 20  # A hidden behind B for a while (measured: 11 of 86 frames)
    alone = {
        name: 1000 * float(np.nanmean(track_recording(Tracker(body, database), r).errors))
        for name, r in (("a", a), ("b", b))
    }
    together_mm = {name: 1000 * float(np.mean(e)) for name, e in errors.items()}
    print(f"mean joint error (mm), tracked together: {together_mm}, alone: {alone}")
    for name in "ab":  # measured: A 149 against 147 alone, B 34 against 33
        assert together_mm[name] <= 1.2 * alone[name], (together_mm, alone)


def test_a_person_who_leaves_and_comes_back_gets_a_new_id_and_only_the_nearest_is_tracked(crossing):
    body, database, a, b = crossing
    tracker = MultiTracker(body, database, params=MultiParams(max_people=1))
    away = range(10, 10 + 60)  # B out of view for 2 s (A alone), then back; last seen in frame 9
    seen: list[tuple[int, list[int], list[int]]] = []
    events = []
    for k in range(80):
        depth = a.depth[k] if k in away else together(a.depth[k], b.depth[k])
        frame = tracker.track(depth, CAMERA, a.background, t=k / 30)
        events += [(k, *e) for e in frame.events]
        seen.append((k, [p.id for p in frame.people if p.person is not None], [p.id for p in frame.tracked]))
    assert seen[0][1:] == ([1, 2], [1])  # both seen, the nearer (B) tracked alone
    assert (0, "untracked", 2) not in events and (0, "tracked", 2) not in events
    assert (10, "tracked", 2) in events  # B gone: A is the nearest now
    lost = [k for k, kind, pid in events if kind == "lost"]
    assert lost and lost[0] == 9 + 45 + 1 and [pid for _, kind, pid in events if kind == "lost"] == [1]
    assert (70, "appeared", 3) in events  # back: a new id, never 1 again
    assert all(1 not in ids for k, ids, _ in seen if k >= 70)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="max_people"):
        MultiParams(max_people=0)
    with pytest.raises(ValueError, match="max_people"):
        MultiParams(max_people=7)


def test_a_person_hidden_for_a_second_keeps_their_id_and_is_back_within_10_frames(data_dir, crossing):
    """A panel (no person: flat) stands in front of the one actor for 1 s: the id stays, nobody is
    new, and within 10 frames after it goes the pose is under 10 cm again (measured: 65 mm at
    once, 54-95 mm over the 10 frames, 64-66 before)."""
    from depthpose.sim.render import render_depth
    from depthpose.sim.scene import box_mesh

    body, database, _, _ = crossing
    actor = load_body_model(data_dir, "female1605")
    motion = load_motion("02_05", actor.rest_joints, data_dir=data_dir, fps=30).slice_time(0.0, 2.7)
    a = simulate_clip(
        motion, actor, CAMERA, sensor_preset("kinect-half"), scene=SCENE, placement=Placement(3.5), seed=3
    )
    vertices, faces = box_mesh([0.0, SCENE.floor_y + 1.1, 2.3], [1.6, 2.2, 0.1])
    rendered = render_depth(vertices, faces, CAMERA)
    panel = np.where(np.isfinite(rendered), np.round(rendered * 1000), 0).astype(np.uint16)
    tracker = MultiTracker(body, database)
    events, errors = [], []
    for k in range(len(a)):
        depth = np.where(panel > 0, panel, a.depth[k]) if 30 <= k < 60 else a.depth[k]
        frame = tracker.track(depth, CAMERA, a.background, t=k / 30)
        events += frame.events
        tracked = frame.tracked
        errors.append(
            1000 * float(np.nanmean(joint_errors(tracked[0].estimate.joints, a.joints[k]))) if tracked else np.nan
        )
        if 30 <= k < 60:
            assert [p.id for p in frame.people] == [1] and frame.people[0].person is None  # kept, unseen
    assert events == [("appeared", 1), ("tracked", 1)]
    assert np.nanmin(errors[60:70]) < 100 and np.nanmean(errors[60:70]) < 100, errors[60:70]
