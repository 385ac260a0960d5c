"""Poses for game clients: a typed pose and a subscriber over Zenoh.

::

    from depthpose.client import PoseSubscriber

    with PoseSubscriber("cam0") as poses:        # via the router of `depthpose up`
        for pose in poses:                       # blocks for the next pose
            hand = pose.joint("HandRight")
            if hand.position is not None:
                x, y, z = hand.position          # metres, camera frame

A :class:`SkeletonPose` (the 20 joints of one frame: positions and tracking states) is exactly
what the gateway answers over HTTP and pushes over its WebSocket, as JSON:
``pose.model_dump_json()`` is one WebSocket message and ``SkeletonPose.model_validate_json(text)``
reads one, so a client may use Zenoh (this module) or the gateway and handle the same type.
Positions are metres in the camera frame of the Kinect SDK (+X to the camera's left, +Y up, +Z
forward, away from the camera), joints in the order of :data:`depthpose.skeleton.JOINT_NAMES`;
``docs/messages.md`` describes the msgpack message on the wire for clients in other languages.
(The tracker's own pose, root position and joint rotations, is
:class:`depthpose.tracker.localopt.Pose`.)

This module needs numpy, msgpack, zenoh and pydantic only (``pip install depthpose``): it
imports nothing of the tracker.

By default a subscriber is a zenoh *client* of the router on
:data:`depthpose.bus.DEFAULT_ENDPOINT`; ``mode="peer"`` with ``connect`` (or ``listen``)
endpoints joins as a peer instead, and ``session=`` reuses a session of the caller's.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Annotated, Literal, cast

import numpy as np
import zenoh
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator

from depthpose import bus
from depthpose.messages import SCHEMA_VERSION, MessageError, PoseMessage, decode
from depthpose.skeleton import JOINT_INDEX, JOINT_NAMES

log = logging.getLogger(__name__)

TrackingState = Literal["not_tracked", "inferred", "tracked"]
Winner = Literal["local", "database", "none"]
Point = tuple[float, float, float]

#: How often a waiting :meth:`PoseSubscriber.get` checks whether the subscriber was closed (s).
_CLOSE_POLL_S = 0.2


def _point(xyz: Iterable[float]) -> Point | None:
    """A finite 3-vector as a tuple of floats; None when any coordinate is NaN or infinite."""
    x, y, z = (float(v) for v in xyz)
    return (x, y, z) if math.isfinite(x) and math.isfinite(y) and math.isfinite(z) else None


class Joint(BaseModel):
    """One joint of a :class:`SkeletonPose`."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field(description="Kinect SDK joint name (depthpose.skeleton.JOINT_NAMES)")
    position: Point | None = Field(
        description="metres in the camera frame (+X to the camera's left, +Y up, +Z forward); "
        "null when not estimated (no person)"
    )
    state: TrackingState = Field(description="tracked, inferred (occluded, estimated) or not_tracked")


class SkeletonPose(BaseModel):
    """The pose of one depth frame: what the gateway's JSON holds and game clients use.

    Built from the wire message by :meth:`from_message`; ``schema_version`` is the message
    schema it came from.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    schema_version: int = Field(description="version of the message schema (docs/messages.md)")
    camera: Annotated[str, AfterValidator(bus.check_camera_id)]
    stream: int = Field(description="id of the capture run; a new one when capture restarts")
    seq: int = Field(description="frame number within the stream, from 0, increasing")
    t_capture_ns: int = Field(description="capture time, Unix time in nanoseconds")
    t_pose_ns: int = Field(description="when fusion published the pose, Unix time in nanoseconds")
    latency_ms: float = Field(description="capture to pose, milliseconds")
    has_person: bool
    joints: tuple[Joint, ...] = Field(description="20 joints in the order of JOINT_NAMES")
    winner: Winner = Field(description="the hypothesis chosen: local optimisation, database lookup, none (no person)")
    local_only: bool = Field(description="no database hypothesis took part (note says why)")
    carried: bool = Field(description="the pose is followed into the next frame")
    view_angle: float | None = Field(description="smoothed viewing direction, radians; null without a person")
    extrema: tuple[Point, ...] = Field(description="geodesic extrema of the body, camera frame, metres")
    timings_ms: dict[str, float] = Field(description="per-stage processing time of this frame, ms")
    note: str = ""

    @field_validator("joints")
    @classmethod
    def _twenty_named_joints(cls, joints: tuple[Joint, ...]) -> tuple[Joint, ...]:
        names = tuple(j.name for j in joints)
        if names != JOINT_NAMES:
            raise ValueError(
                f"`joints` must be the {len(JOINT_NAMES)} joints {', '.join(JOINT_NAMES)} in order, "
                f"got {', '.join(names) or 'none'}"
            )
        return joints

    @classmethod
    def from_message(cls, message: PoseMessage) -> SkeletonPose:
        """The pose of a decoded wire message; :class:`depthpose.messages.MessageError` (reason
        ``field``) when it names an invalid camera id."""
        joints = tuple(
            Joint(name=name, position=_point(xyz), state=cast(TrackingState, state))
            for name, xyz, state in zip(JOINT_NAMES, message.joints, message.states)
        )
        view_angle = float(message.view_angle)
        try:
            return cls(
                schema_version=SCHEMA_VERSION,
                camera=message.camera,
                stream=message.stream,
                seq=message.seq,
                t_capture_ns=message.t_capture_ns,
                t_pose_ns=message.t_pose_ns,
                latency_ms=message.latency_ms,
                has_person=message.has_person,
                joints=joints,
                winner=cast(Winner, message.winner),
                local_only=message.local_only,
                carried=message.carried,
                view_angle=view_angle if math.isfinite(view_angle) else None,
                extrema=tuple(p for p in map(_point, message.extrema) if p is not None),
                timings_ms=dict(message.timings_ms),
                note=message.note,
            )
        except ValidationError as exc:
            raise MessageError("field", f"not a valid pose: {exc.errors()[0]['msg']}") from None

    @classmethod
    def from_payload(cls, payload: bytes) -> SkeletonPose:
        """The pose in a zenoh payload (msgpack); raises :class:`depthpose.messages.MessageError`."""
        return cls.from_message(decode(payload, PoseMessage))

    def joint(self, name: str) -> Joint:
        """The joint called ``name`` (a Kinect SDK name, e.g. ``"HandRight"``)."""
        try:
            return self.joints[JOINT_INDEX[name]]
        except KeyError:
            raise KeyError(f"no joint {name!r}; joints: {', '.join(JOINT_NAMES)}") from None

    def positions(self) -> np.ndarray:
        """(20, 3) float64 metres, camera frame, NaN where a joint has no position."""
        return np.array(
            [j.position if j.position is not None else (np.nan,) * 3 for j in self.joints], dtype=np.float64
        )


class PoseSubscriber:
    """The poses of one camera (``"*"``: every camera) as they arrive over Zenoh.

    Without ``callback``, poses wait in a queue of ``queue_size`` (the newest win: when the
    consumer falls behind, the oldest are dropped and counted) for :meth:`get` or iteration.
    With ``callback``, it is called with each pose on zenoh's receive thread: keep it short
    (hand the pose to your own thread or event loop).

    Parameters
    ----------
    camera : str
        A camera id (``cam0``) or ``"*"``.
    connect, listen : sequence of str
        Zenoh endpoints (``tcp/HOST:PORT``); default: the router of ``depthpose up``.
    mode : {"client", "peer"}
        Through a router (client) or as a peer.
    session : zenoh.Session, optional
        Use this open session (not closed by :meth:`close`) instead of opening one.
    callback : callable, optional
        ``callback(pose)`` for every valid pose, instead of the queue.
    queue_size : int
        Poses kept for :meth:`get` (>= 1).

    Use it as a context manager, or call :meth:`close`.  Opening a client session waits
    until the router is reachable.
    """

    def __init__(
        self,
        camera: str = "*",
        *,
        connect: Sequence[str] = (bus.DEFAULT_ENDPOINT,),
        listen: Sequence[str] = (),
        mode: str = "client",
        session: zenoh.Session | None = None,
        callback: Callable[[SkeletonPose], None] | None = None,
        queue_size: int = 8,
    ) -> None:
        self.key = bus.pose_key(camera)
        if mode not in ("client", "peer"):
            raise ValueError(f"`mode` must be 'client' or 'peer', got {mode!r}")
        self._counters = bus.Counters()
        self._callback = callback
        self._inbox = None if callback is not None else bus.Inbox("pose", self._counters, capacity=queue_size)
        self._owns_session = session is None
        if session is None:
            session = bus.open_session(bus.BusSettings(mode=mode, connect=tuple(connect), listen=tuple(listen)))
        self._session = session
        self._closed = False
        self._subscriber = session.declare_subscriber(self.key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        if self._inbox is not None:
            self._inbox.put(payload)
            return
        self._counters.add("pose_received")
        pose = self._decode(payload)
        if pose is not None and self._callback is not None:
            try:
                self._callback(pose)
            except Exception:  # a client's bug must not kill zenoh's thread
                log.exception("the pose callback raised")

    def _decode(self, payload: bytes) -> SkeletonPose | None:
        try:
            return SkeletonPose.from_payload(payload)
        except MessageError as exc:
            self._counters.add("pose_rejected")
            self._counters.reject(exc.reason)
            log.warning("rejected a pose message on %s: %s", self.key, exc)
            return None

    def get(self, timeout: float | None = None) -> SkeletonPose | None:
        """The next valid pose, waiting up to ``timeout`` seconds (None: until one comes or
        the subscriber is closed); None when none came."""
        if self._inbox is None:
            raise RuntimeError("a subscriber with a callback has no queue to get from")
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._closed:
            wait = _CLOSE_POLL_S if deadline is None else min(_CLOSE_POLL_S, deadline - time.monotonic())
            if wait < 0:
                return None
            payload = self._inbox.take(max(0.0, wait))
            if payload is not None:
                pose = self._decode(payload)
                if pose is not None:
                    return pose
        return None

    def __iter__(self) -> Iterator[SkeletonPose]:
        """The poses as they come, until the subscriber is closed."""
        while True:
            pose = self.get()
            if pose is None:
                return
            yield pose

    @property
    def stats(self) -> dict[str, int]:
        """Poses ``received``, ``dropped`` (queue full) and ``rejected`` (invalid) so far."""
        counts, _ = self._counters.snapshot()
        return {name: counts.get(f"pose_{name}", 0) for name in ("received", "dropped", "rejected")}

    def close(self) -> None:
        """Stop receiving (a waiting :meth:`get` returns None); close the session if it is ours."""
        if self._closed:
            return
        self._closed = True
        try:
            self._subscriber.undeclare()
        except zenoh.ZError:  # the caller's session is closed already
            pass
        if self._owns_session:
            self._session.close()

    def __enter__(self) -> PoseSubscriber:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
