"""The gateway's response schemas (it is read-only: there are no request bodies).

The pose itself is :class:`depthpose.client.SkeletonPose`, shared with the client library.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field


class ErrorDetail(BaseModel):
    error: str = Field(description="a stable code: unknown_camera, no_pose_yet, no_frame_yet")
    message: str


class ErrorResponse(BaseModel):
    """The body of a 404 or 503 answer (FastAPI's own 422 has a list as ``detail``)."""

    detail: ErrorDetail


class Percentiles(BaseModel):
    n: int = Field(description="values in the window")
    p50: float
    p95: float
    p99: float


class DepthInfo(BaseModel):
    width: int
    height: int
    seq: int
    age_s: float = Field(description="seconds since the gateway received the frame")


class CameraInfo(BaseModel):
    camera: str
    services: dict[str, int] = Field(description="live instances per service (liveliness)")
    poses: int = Field(description="poses the gateway received")
    pose_fps: float | None = Field(description="poses per second over the last seconds; null before two")
    last_seq: int | None
    last_pose_age_s: float | None = Field(description="seconds since the last pose arrived")
    has_person: bool | None = Field(description="whether the last pose found a person")
    people_tracked: int = Field(description="people the newest frame tracks (a skeleton each)")
    people_detected: int = Field(description="people the newest frame sees but does not track (--max-people)")
    depth: DepthInfo | None = Field(description="the newest depth frame, served at depth.png")


class PersonInfo(BaseModel):
    id: int = Field(description="the person's id: kept while they stay in view, not reused")
    state: Literal["tracked", "detected", "hidden"]
    position: list[float] = Field(description="where they stand (centroid), metres, camera frame")
    has_pose: bool = Field(description="their pose is served at people/{id}/pose")


class EventInfo(BaseModel):
    seq: int = Field(description="the frame it happened in")
    kind: Literal["appeared", "tracked", "untracked", "lost"]
    person: int


class PeopleInfo(BaseModel):
    camera: str
    seq: int | None = Field(description="the newest frame a pose came of; null before the first")
    people: list[PersonInfo] = Field(description="everyone in view in that frame, nearest first")
    events: list[EventInfo] = Field(description="the recent events, oldest first")


class CameraList(BaseModel):
    cameras: list[CameraInfo]


class StageMetrics(BaseModel):
    """One service of one camera, summed over its live instances."""

    service: str
    instances: int = Field(description="live instances (liveliness)")
    reporting: int = Field(description="instances whose metrics messages the gateway holds")
    frames: int = Field(description="messages the stage published (frames, features, hypotheses, poses)")
    fps: float | None = Field(description="published per second between the last two metrics messages")
    latency_ms: Percentiles | None = Field(
        description="processing time per frame, from the per-stage timings of the last poses; "
        "null for capture and before any pose"
    )
    received: dict[str, int] = Field(description="messages received per input")
    dropped: int = Field(description="input messages dropped unprocessed (newest wins), after the warm-up")
    dropped_warmup: int = Field(0, description="input messages dropped before the stage's first output")
    rejected: int = Field(description="input messages rejected as invalid")
    rejected_by_reason: dict[str, int]
    counters: dict[str, int] = Field(description="every counter the service reports")
    reported_timings_ms: dict[str, dict[str, float]] = Field(
        description="the service's own timing summaries (n, p50, p99 over its window), per instance "
        "merged by taking the largest"
    )


class CameraMetrics(BaseModel):
    camera: str
    stages: list[StageMetrics] = Field(description="capture, features, lookup, fusion, in that order")
    poses: int
    pose_fps: float | None
    latency_ms: Percentiles | None = Field(description="capture to pose over the last poses")


class GatewayMetrics(BaseModel):
    rejected: dict[str, int] = Field(description="invalid messages the gateway ignored, per kind")
    websocket_clients: int
    websocket_dropped: int = Field(description="poses not sent to a WebSocket client that fell behind")
    cameras_forgotten: int = Field(
        0, description="camera states dropped: quiet for 10 minutes, or past 32 cameras, without a live service"
    )


class MetricsReport(BaseModel):
    window: int = Field(description="poses the percentiles are taken over (at most)")
    cameras: list[CameraMetrics]
    gateway: GatewayMetrics


class ServiceInstance(BaseModel):
    service: str
    instance: str
    camera: str | None = Field(description="the camera it serves; null for the router and the gateway")


class CameraHealth(BaseModel):
    camera: str
    alive: dict[str, int] = Field(description="live instances per service")
    missing: list[str] = Field(description="required services without a live instance")
    unhealthy: dict[str, list[str]] = Field(
        default_factory=dict,
        description="live instances that report a problem in their metrics (e.g. capture: no frame from the "
        "camera for 2 s), by SERVICE/INSTANCE",
    )
    starting: dict[str, str] = Field(
        default_factory=dict,
        description="live instances without an output yet (compiling kernels, ...), by SERVICE/INSTANCE",
    )


class Health(BaseModel):
    status: Literal["ok", "starting", "unavailable"] = Field(
        description="ok; starting: every problem is a live service before its first output; unavailable"
    )
    zenoh: Literal["connecting", "connected", "disconnected"]
    required: list[str] = Field(description="services every camera needs")
    cameras: list[CameraHealth] = Field(
        description="the configured camera and every camera with a live pipeline service"
    )
    instances: list[ServiceInstance]
    problems: list[str] = Field(description="why the status is not ok; empty when it is")


class Skeleton(BaseModel):
    joints: list[str] = Field(description="joint names in the order of a pose's joints")
    parents: list[int] = Field(description="parent index of each joint, -1 for the root")
    bones: list[tuple[int, int]] = Field(description="(parent, child) joint index pairs")
    tracking_states: list[str]
    frame: str = Field(description="the coordinate frame of positions")
