"""The tracker's results as wire messages and back: the library's edge to :mod:`depthpose.messages`.

The wire layer (:mod:`depthpose.messages`, :mod:`depthpose.client`) has types of its own and
imports nothing of the library; the services convert here between those and the tracker's
dataclasses (:class:`~depthpose.tracker.tracker.FrameFeatures`,
:class:`~depthpose.tracker.tracker.PoseEstimate`, :class:`~depthpose.tracker.localopt.Pose`),
so that neither side's types leak into the other.  Arrays pass through unchanged (no copy):
a decoded message's arrays are read-only views of the payload.
"""

from __future__ import annotations

from depthpose.messages import FeaturesMessage, JointRotations, PoseMessage
from depthpose.tracker.localopt import Pose
from depthpose.tracker.tracker import FrameFeatures, PoseEstimate


def pose_to_wire(pose: Pose) -> JointRotations:
    """The wire form of a tracker pose (root position and rotations)."""
    return JointRotations(pose.root_position, pose.rotations)


def pose_from_wire(pose: JointRotations) -> Pose:
    """The tracker pose of a wire pose."""
    return Pose(pose.root_position, pose.rotations)


def features_to_message(
    features: FrameFeatures, *, camera: str, stream: int, seq: int, t_capture_ns: int
) -> FeaturesMessage:
    """The features message of a frame's features, for the frame these header fields name."""
    return FeaturesMessage(
        camera=camera,
        stream=stream,
        seq=seq,
        t_capture_ns=t_capture_ns,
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


def features_from_message(message: FeaturesMessage) -> FrameFeatures:
    """The tracker's features of a (validated) features message."""
    return FrameFeatures(
        has_person=message.has_person,
        cloud=message.cloud,
        depth_m=message.depth_m,
        intrinsics=message.intrinsics,
        centroid=message.centroid,
        view_angle=message.view_angle,
        extrema=message.extrema,
        timings_ms=message.timings_ms,
        to_camera=message.to_camera,
    )


def estimate_to_message(
    frame: FeaturesMessage,
    estimate: PoseEstimate,
    *,
    carried: bool,
    local_only: bool,
    t_pose_ns: int,
    timings_ms: dict[str, float],
) -> PoseMessage:
    """The pose message of a tracker estimate, for the frame whose features ``frame`` holds."""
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
    )
