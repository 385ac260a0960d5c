"""The tracker's results as wire messages and back: the library's edge to :mod:`depthpose.messages`.

The wire layer (:mod:`depthpose.messages`, :mod:`depthpose.client`) has types of its own and
imports nothing of the library; the services convert here between those and the tracker's
dataclasses (:class:`~depthpose.tracker.tracker.FrameFeatures`,
:class:`~depthpose.tracker.tracker.PoseEstimate`, :class:`~depthpose.tracker.localopt.Pose`),
so that neither side's types leak into the other.  Arrays pass through unchanged (no copy):
a decoded message's arrays are read-only views of the payload.
"""

from __future__ import annotations

from depthpose.messages import FeaturesMessage, JointRotations, PersonEvent, PersonFeatures, PersonInView, PoseMessage
from depthpose.tracker.localopt import Pose
from depthpose.tracker.multi import PeopleFrame
from depthpose.tracker.tracker import FrameFeatures, PoseEstimate


def pose_to_wire(pose: Pose) -> JointRotations:
    """The wire form of a tracker pose (root position and rotations)."""
    return JointRotations(pose.root_position, pose.rotations)


def pose_from_wire(pose: JointRotations) -> Pose:
    """The tracker pose of a wire pose."""
    return Pose(pose.root_position, pose.rotations)


def person_features_to_wire(person: int, features: FrameFeatures) -> PersonFeatures:
    """The wire form of one tracked person's features."""
    return PersonFeatures(
        person=person,
        has_person=features.has_person,
        intrinsics=features.intrinsics,
        cloud=features.cloud,
        depth_m=features.depth_m,
        centroid=features.centroid,
        view_angle=features.view_angle,
        extrema=features.extrema,
        timings_ms=features.timings_ms,
        to_camera=features.to_camera,
    )


def person_features_from_wire(person: PersonFeatures) -> FrameFeatures:
    """The tracker's features of one tracked person of a (validated) features message."""
    return FrameFeatures(
        has_person=person.has_person,
        cloud=person.cloud,
        depth_m=person.depth_m,
        intrinsics=person.intrinsics,
        centroid=person.centroid,
        view_angle=person.view_angle,
        extrema=person.extrema,
        timings_ms=person.timings_ms,
        to_camera=person.to_camera,
    )


def people_to_wire(frame: PeopleFrame) -> tuple[tuple[PersonInView, ...], tuple[PersonEvent, ...]]:
    """The people of a frame and their events as the messages list them."""
    people = tuple(
        PersonInView(
            id=p.id,
            state=p.state,
            position=(float(p.place[0]), float(p.place[1]), float(p.place[2])),
        )
        for p in frame.people
    )
    return people, tuple(PersonEvent(kind, person) for kind, person in frame.events)


def estimate_to_message(
    frame: FeaturesMessage,
    estimate: PoseEstimate,
    *,
    person: int,
    carried: bool,
    local_only: bool,
    t_pose_ns: int,
    timings_ms: dict[str, float],
) -> PoseMessage:
    """The pose message of ``person``'s estimate (NO_PERSON: no one tracked), for the frame whose
    features ``frame`` holds (with its people and events)."""
    return PoseMessage(
        camera=frame.camera,
        stream=frame.stream,
        seq=frame.seq,
        t_capture_ns=frame.t_capture_ns,
        t_pose_ns=t_pose_ns,
        latency_ms=(t_pose_ns - frame.t_capture_ns) / 1e6,
        has_person=estimate.has_person,
        joints=estimate.joints,
        bone_scales=estimate.bone_scales,
        orientations=estimate.orientations,
        states=tuple(estimate.states),
        winner=estimate.winner,
        local_only=local_only,
        carried=carried,
        pose=None if estimate.pose is None else pose_to_wire(estimate.pose),
        view_angle=estimate.view_angle,
        extrema=estimate.extrema20,
        scores=dict(estimate.scores),
        timings_ms=timings_ms,
        note=estimate.note,
        person=person,
        people=frame.people,
        events=frame.events,
    )
