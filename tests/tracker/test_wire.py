"""The library's edge to the wire: the tracker's results as messages and back, unchanged."""

from __future__ import annotations

import math

import numpy as np

from depthpose.camera import SR4000
from depthpose.messages import (
    EVENT_KINDS,
    MAX_EXTREMA,
    MAX_TRACKED_PEOPLE,
    FeaturesMessage,
    PersonEvent,
    PersonInView,
    PoseMessage,
    decode,
    encode,
)
from depthpose.skeleton import N_JOINTS
from depthpose.tracker.localopt import Pose
from depthpose.tracker.multi import EVENTS, MAX_PEOPLE, PeopleFrame, SeenPerson
from depthpose.tracker.people import Person
from depthpose.tracker.tracker import N_VOTING_EXTREMA, FrameFeatures, PoseEstimate
from depthpose.tracker.wire import (
    estimate_to_message,
    people_to_wire,
    person_features_from_wire,
    person_features_to_wire,
    pose_from_wire,
    pose_to_wire,
)

rng = np.random.default_rng(3)
HEADER = {"camera": "cam0", "stream": 2, "seq": 9, "t_capture_ns": 1_765_000_000_000_000_000}


def _features() -> FrameFeatures:
    return FrameFeatures(
        has_person=True,
        cloud=(rng.normal(size=(300, 3)) * 0.3 + [0.0, 0.0, 3.0]).astype(np.float32),  # a body 3 m away
        depth_m=rng.random(SR4000.shape).astype(np.float32),
        intrinsics=SR4000,
        centroid=rng.normal(size=3),
        view_angle=0.4,
        extrema=rng.normal(size=(20, 3)),
        timings_ms={"prep": 0.5, "extrema": 1.5},
    )


PEOPLE = (PersonInView(4, "tracked", (0.1, 0.0, 3.0)), PersonInView(2, "detected", (1.0, 0.0, 4.0)))


def _message(features: FrameFeatures) -> FeaturesMessage:
    return FeaturesMessage(**HEADER, tracked=(person_features_to_wire(4, features),), people=PEOPLE)


def test_the_wire_holds_as_many_extrema_as_the_vote_uses_and_as_many_people_as_are_tracked():
    assert MAX_EXTREMA == N_VOTING_EXTREMA
    assert MAX_TRACKED_PEOPLE == MAX_PEOPLE and EVENT_KINDS == EVENTS


def test_the_people_of_a_frame_go_on_the_wire_with_their_state_and_events():
    mask = np.zeros(SR4000.shape, bool)
    seen = Person(mask=mask, n_points=0, centroid=np.array([0.1, 0.0, 3.0]), height_m=1.7, width_m=0.5, depth_m=0.3)
    frame = PeopleFrame(
        [
            SeenPerson(4, seen, True, seen.centroid),
            SeenPerson(2, seen, False, np.array([1.0, 0.0, 4.0])),
            SeenPerson(1, None, True, np.array([-1.0, 0.0, 3.5])),
        ],
        [("appeared", 4), ("lost", 3)],
    )
    people, events = people_to_wire(frame)
    assert [(p.id, p.state, p.position) for p in people] == [
        (4, "tracked", (0.1, 0.0, 3.0)),
        (2, "detected", (1.0, 0.0, 4.0)),
        (1, "hidden", (-1.0, 0.0, 3.5)),
    ]
    assert events == (PersonEvent("appeared", 4), PersonEvent("lost", 3))


def test_features_round_trip_through_a_message():
    sent = _features()
    message = decode(encode(_message(sent)), FeaturesMessage)
    assert message.people == PEOPLE and message.tracked[0].person == 4
    got = person_features_from_wire(message.tracked[0])
    for name in ("cloud", "depth_m", "centroid", "extrema"):
        np.testing.assert_array_equal(getattr(got, name), getattr(sent, name))
        assert getattr(got, name).dtype == getattr(sent, name).dtype
    assert (got.has_person, got.intrinsics, got.view_angle, got.timings_ms) == (
        sent.has_person,
        sent.intrinsics,
        sent.view_angle,
        sent.timings_ms,
    )


def test_an_estimate_becomes_the_pose_message_of_its_frame():
    frame = _message(_features())
    pose = Pose(rng.normal(size=3), np.tile(np.eye(3), (N_JOINTS, 1, 1)))
    estimate = PoseEstimate(
        joints=rng.normal(size=(N_JOINTS, 3)),
        states=("tracked",) * N_JOINTS,
        winner="database",
        has_person=True,
        timings_ms={"prep": 1.0},
        extrema5=rng.normal(size=(5, 3)),
        extrema20=rng.normal(size=(20, 3)),
        scores={"local": (0.1, 0.2), "database": (0.05, 0.1)},
        view_angle=0.4,
        pose=pose,
        note="n",
    )
    t_pose_ns = HEADER["t_capture_ns"] + 12_500_000
    message = decode(
        encode(
            estimate_to_message(
                frame,
                estimate,
                person=4,
                carried=True,
                local_only=False,
                t_pose_ns=t_pose_ns,
                timings_ms={"total": 12.0},
            )
        ),
        PoseMessage,
    )
    assert (message.camera, message.stream, message.seq, message.t_capture_ns) == tuple(HEADER.values())
    assert math.isclose(message.latency_ms, 12.5) and message.winner == "database" and message.carried
    assert message.person == 4 and message.people == PEOPLE
    np.testing.assert_array_equal(message.joints, estimate.joints)
    np.testing.assert_array_equal(message.extrema, estimate.extrema20)
    back = pose_from_wire(message.carried_pose)
    assert isinstance(back, Pose)
    np.testing.assert_array_equal(back.root_position, pose.root_position)
    np.testing.assert_array_equal(back.rotations, pose.rotations)
    assert pose_to_wire(back).rotations is back.rotations
