"""What the gateway knows, kept up to date by its zenoh subscriptions.

Subscriptions (all callbacks, on zenoh's threads; everything they touch is behind one lock):

- ``depthpose/*/pose``: the poses (as :class:`depthpose.client.SkeletonPose`, serialised to JSON
  once and handed to every WebSocket :class:`PoseListener` of that camera);
- ``depthpose/*/metrics/*/*``: every service instance's metrics messages;
- liveliness ``depthpose/@alive/**`` (with history): which service instances run;
- ``depthpose/*/frame`` (optional): the newest depth frame per camera, kept undecoded and
  turned into a PNG only when asked for.

The zenoh session is opened by :meth:`GatewayState.connect`, which waits for the router
(a client session does): the app runs it on a thread, so that HTTP answers from the start
(``/health`` says ``connecting`` meanwhile).
"""

from __future__ import annotations

import asyncio
import collections
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import zenoh

from depthpose import bus
from depthpose.client import Person, PoseSubscriber, SkeletonPose
from depthpose.messages import NO_PERSON, FrameMessage, MessageError, MetricsMessage, decode
from depthpose.services.gateway import schemas
from depthpose.services.gateway.settings import PIPELINE

log = logging.getLogger(__name__)

#: Services whose instances serve no single camera (their instance ids name no camera).
HUB_SERVICES: tuple[str, ...] = ("router", "gateway")
#: The timings of a pose (tracker stage names) that make up each service's processing time;
#: lookup and fusion count only frames with a person (without one they do not run).
STAGE_TIMINGS: dict[str, tuple[str, ...]] = {
    "features": ("prep", "extrema"),
    "lookup": ("lookup",),
    "fusion": ("local_opt", "voting"),
}
#: The depth frames of every camera (:func:`depthpose.bus.frame_key` takes no wildcard).
FRAME_KEYS = "depthpose/*/frame"
#: Poses per second are counted over this many recent seconds.
FPS_WINDOW_S = 2.0


#: The cameras the gateway keeps a state (and a newest frame) for, at most: past this a new
#: camera's state replaces the one longest quiet among those without a live service, so that
#: messages on ever new camera ids (a misconfigured client, an intruder) cannot grow it.  The
#: metrics reports of service instances without a liveliness token are bounded alike: past
#: this many, the oldest goes.
MAX_CAMERAS = 32
#: A camera without a live service whose last pose or frame is older than this is forgotten
#: (seconds).
FORGET_AFTER_S = 600.0


def _depth_info_of(frame: FrameMessage, arrived: float) -> schemas.DepthInfo:
    """A frame's size and seq, and its age (``arrived``: monotonic seconds)."""
    return schemas.DepthInfo(
        width=frame.intrinsics.width, height=frame.intrinsics.height, seq=frame.seq, age_s=time.monotonic() - arrived
    )


def percentiles(values) -> schemas.Percentiles | None:
    """n, p50, p95 and p99 of ``values`` (None when empty)."""
    if not values:
        return None
    p50, p95, p99 = np.percentile(np.fromiter(values, dtype=np.float64), (50, 95, 99))
    return schemas.Percentiles(n=len(values), p50=float(p50), p95=float(p95), p99=float(p99))


def render_depth_png(depth: np.ndarray) -> bytes:
    """A depth image (H, W) uint16 mm as a colour-mapped PNG (near red, far blue, no reading black)."""
    import cv2

    from depthpose.draw import depth_to_rgb

    ok, png = cv2.imencode(".png", np.ascontiguousarray(depth_to_rgb(depth)[:, :, ::-1]))
    if not ok:
        raise RuntimeError(f"cv2 could not encode a {depth.shape} depth image as PNG")
    return png.tobytes()


def instance_camera(service: str, instance: str) -> str | None:
    """The camera a service instance serves (None for the hub services or a foreign id)."""
    if service in HUB_SERVICES:
        return None
    try:
        return bus.parse_instance(instance)[0]
    except ValueError:
        return None


class PoseListener:
    """One WebSocket's poses: JSON texts offered from zenoh's thread, awaited on its event loop.

    At most ``capacity`` wait; when the client falls behind, the oldest are dropped and
    counted (a client never makes the gateway's memory grow).
    """

    def __init__(
        self, camera: str | None, loop: asyncio.AbstractEventLoop, capacity: int, person: int | None = None
    ) -> None:
        self.camera, self.person = camera, person
        self.dropped = 0
        self._loop = loop
        self._queue: asyncio.Queue[str] = asyncio.Queue(capacity)

    def wants(self, pose: SkeletonPose) -> bool:
        """Whether this listener streams ``pose`` (its camera; its person, when it asked for one)."""
        return self.camera in (None, pose.camera) and self.person in (None, pose.person)

    def offer(self, text: str) -> None:
        """Queue a pose (any thread)."""
        try:
            self._loop.call_soon_threadsafe(self._put, text)
        except RuntimeError:  # the event loop is closed: the server stops
            pass

    def _put(self, text: str) -> None:
        if self._queue.full():
            self._queue.get_nowait()
            self.dropped += 1
        self._queue.put_nowait(text)

    async def next(self) -> str:
        return await self._queue.get()


#: Events kept per camera for ``/people`` (the newest).
RECENT_EVENTS = 32


@dataclass
class _Camera:
    """The poses and frames of one camera."""

    window: int
    poses: int = 0
    #: The newest pose of the camera's main person: the nearest tracked one (or of no one).
    latest: SkeletonPose | None = None
    latest_json: str | None = None
    latest_at: float = 0.0
    #: Tracked person id -> (their newest pose, its JSON), for those the newest frame tracks.
    by_person: dict[int, tuple[SkeletonPose, str]] = field(default_factory=dict)
    frame_key: tuple[int, int] | None = None  # (stream, seq) of the newest frame a pose came of
    people: tuple[Person, ...] = ()  # of the newest frame
    events: collections.deque = field(default_factory=lambda: collections.deque(maxlen=RECENT_EVENTS))
    arrivals: collections.deque = field(default_factory=lambda: collections.deque(maxlen=256))
    latency: collections.deque = field(init=False)
    stage_ms: dict[str, collections.deque] = field(init=False)
    frame: bytes | None = None
    frame_at: float = 0.0
    decoded: tuple[bytes, FrameMessage] | None = None  # (a frame payload, its message)
    png: tuple[bytes, bytes] | None = None  # (a frame payload, its PNG)

    def __post_init__(self) -> None:
        self.latency = collections.deque(maxlen=self.window)
        self.stage_ms = {s: collections.deque(maxlen=self.window) for s in STAGE_TIMINGS}

    def add(self, pose: SkeletonPose, text: str, now: float) -> None:
        self.poses += 1
        key = (pose.stream, pose.seq)
        if key != self.frame_key:  # the first pose of a frame: its people and events
            self.frame_key, self.people = key, pose.people
            self.arrivals.append(now)
            self.events.extend((pose.seq, e) for e in pose.events)
            tracked = {p.id for p in pose.people if p.state == "tracked"}
            self.by_person = {k: v for k, v in self.by_person.items() if k in tracked}
        if pose.person != NO_PERSON:
            self.by_person[pose.person] = (pose, text)
        main = next((p.id for p in pose.people if p.state == "tracked"), NO_PERSON)
        if pose.person == main or self.latest is None:
            self.latest, self.latest_json = pose, text
        self.latest_at = now
        self.latency.append(pose.latency_ms)
        for stage, keys in STAGE_TIMINGS.items():
            if (stage == "features" or pose.has_person) and all(k in pose.timings_ms for k in keys):
                self.stage_ms[stage].append(sum(pose.timings_ms[k] for k in keys))

    @property
    def active_at(self) -> float:
        """When a pose or a frame last came (monotonic seconds)."""
        return max(self.latest_at, self.frame_at)

    def fps(self, now: float) -> float | None:
        recent = [t for t in self.arrivals if t >= now - FPS_WINDOW_S]
        if len(recent) < 2:
            return 0.0 if self.poses >= 2 else None
        span = recent[-1] - recent[0]
        return (len(recent) - 1) / span if span > 0 else None


@dataclass
class _Reported:
    """The last two metrics messages of a service instance."""

    latest: MetricsMessage
    previous: MetricsMessage | None = None

    def fps(self) -> float | None:
        published = self.latest.counters.get("published", 0)
        if self.previous is not None and self.latest.uptime_s > self.previous.uptime_s:
            return (published - self.previous.counters.get("published", 0)) / (
                self.latest.uptime_s - self.previous.uptime_s
            )
        return published / self.latest.uptime_s if self.latest.uptime_s > 0 else None


class GatewayState:
    """The gateway's view of the system (see the module docstring).

    Parameters
    ----------
    bus_settings : BusSettings
        How to join the zenoh network.
    camera : str
        The camera expected to be served (always listed, checked by :meth:`health`).
    require : tuple of str
        Services each camera needs for :meth:`health` to be ok.
    depth_preview : bool
        Subscribe to the depth frames (for :meth:`depth_png`).
    window : int
        Poses the percentiles are taken over.
    websocket_queue : int
        Poses a WebSocket client may fall behind by.
    """

    def __init__(
        self,
        bus_settings: bus.BusSettings,
        *,
        camera: str = bus.DEFAULT_CAMERA,
        require: tuple[str, ...] = PIPELINE,
        depth_preview: bool = True,
        window: int = 300,
        websocket_queue: int = 64,
    ) -> None:
        self.bus_settings = bus_settings
        self.camera = bus.check_camera_id(camera)
        self.require = tuple(require)
        self.depth_preview = depth_preview
        self.window = window
        self.websocket_queue = websocket_queue
        self._lock = threading.Lock()
        self._session: zenoh.Session | None = None
        self._declared: list = []
        self._closed = False
        self._cameras: dict[str, _Camera] = {}
        self._alive: set[tuple[str, str]] = set()
        self._reported: dict[tuple[str, str, str], _Reported] = {}  # (camera, service, instance)
        self._listeners: set[PoseListener] = set()
        self._rejected: collections.Counter[str] = collections.Counter()
        self._rejections_log = bus.RateLimitedLog(log)
        self._websocket_dropped = 0
        self._forgotten = 0  # camera states dropped (MAX_CAMERAS, FORGET_AFTER_S)
        self._poses: PoseSubscriber | None = None
        #: Called with every valid pose as it arrives, on zenoh's thread, outside the lock
        #: (the Prometheus histograms: :class:`depthpose.services.gateway.routers.metrics.PrometheusMetrics`).
        self.pose_observers: list[Callable[[SkeletonPose], None]] = []
        self.open_error: str | None = None
        self.token_key = bus.alive_key("gateway", bus.instance_id("gateway"))

    # --- zenoh

    def connect(self) -> None:
        """Open the session (waits for the router) and declare the subscriptions."""
        try:
            session = bus.open_session(self.bus_settings)
        except Exception as exc:  # a bad zenoh config file, an endpoint zenoh refuses
            log.exception("gateway: cannot open the zenoh session")
            self.open_error = f"{type(exc).__name__}: {exc}"
            return
        with self._lock:
            if self._closed:
                session.close()
                return
            self._session = session
        try:
            self._poses = PoseSubscriber("*", session=session, callback=self._on_pose)
            declared = [
                self._poses,
                session.declare_subscriber(bus.metrics_key(), self._on_metrics),
                session.liveliness().declare_subscriber(bus.alive_key(), self._on_alive, history=True),
            ]
            if self.depth_preview:
                declared.append(session.declare_subscriber(FRAME_KEYS, self._on_frame))
            # Last: the token tells that every subscription is in place.
            declared.append(session.liveliness().declare_token(self.token_key))
        except zenoh.ZError:
            if self._closed:  # closed while declaring: the session is gone
                return
            raise
        self._declared = declared
        log.info("gateway: zenoh session open (%s)", self.bus_settings.mode)

    def close(self) -> None:
        """Undeclare everything and close the session."""
        with self._lock:
            self._closed = True
            session, self._session = self._session, None
        for entity in reversed(self._declared):
            try:
                (entity.close if isinstance(entity, PoseSubscriber) else entity.undeclare)()
            except zenoh.ZError:
                pass
        self._declared = []
        if session is not None:
            session.close()

    def zenoh_status(self) -> str:
        session = self._session
        if session is None:
            return "disconnected" if self.open_error else "connecting"
        info = session.info
        linked = list(info.routers_zid()) or (self.bus_settings.mode == "peer" and list(info.peers_zid()))
        return "connected" if linked else "disconnected"

    # --- zenoh callbacks

    def _camera(self, camera: str) -> _Camera:
        """The state of ``camera`` (lock held), made when new: forgetting first the cameras
        quiet for :data:`FORGET_AFTER_S` and, past :data:`MAX_CAMERAS`, the quietest, of
        those without a live service."""
        found = self._cameras.get(camera)
        if found is None:
            now = time.monotonic()
            live = set(self._alive_by_camera())
            idle = sorted((e.active_at, c) for c, e in self._cameras.items() if c not in live and c != self.camera)
            for at, old in idle:
                if now - at > FORGET_AFTER_S or len(self._cameras) >= MAX_CAMERAS:
                    del self._cameras[old]
                    self._forgotten += 1
            found = self._cameras[camera] = _Camera(self.window)
        return found

    def _on_pose(self, pose: SkeletonPose) -> None:
        text = pose.to_json()
        now = time.monotonic()
        with self._lock:
            self._camera(pose.camera).add(pose, text, now)
            listeners = [lst for lst in self._listeners if lst.wants(pose)]
        for listener in listeners:
            listener.offer(text)
        for observe in self.pose_observers:
            observe(pose)

    def _reject(self, kind: str, exc: MessageError, key) -> None:
        with self._lock:
            self._rejected[kind] += 1
        self._rejections_log.warning("gateway: rejected a %s message on %s: %s", kind, key, exc)

    def _on_metrics(self, sample: zenoh.Sample) -> None:
        try:
            message = decode(sample.payload.to_bytes(), MetricsMessage)
            bus.check_camera_id(message.camera)
        except (MessageError, ValueError) as exc:
            self._reject(
                "metrics", exc if isinstance(exc, MessageError) else MessageError("field", str(exc)), sample.key_expr
            )
            return
        key = (message.camera, message.service, message.instance)
        with self._lock:
            old = self._reported.get(key)
            if old is None and key[1:] not in self._alive:  # reports of no live instance: a bounded few
                orphans = [k for k in self._reported if k[1:] not in self._alive]
                for stale in orphans[: max(0, len(orphans) + 1 - MAX_CAMERAS)]:
                    del self._reported[stale]
                    self._forgotten += 1
            self._reported[key] = _Reported(message, old.latest if old else None)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) != 4:
            return
        service, instance = parts[2], parts[3]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add((service, instance))
            else:
                self._alive.discard((service, instance))
                for key in [k for k in self._reported if k[1:] == (service, instance)]:
                    del self._reported[key]

    def _on_frame(self, sample: zenoh.Sample) -> None:
        camera = str(sample.key_expr).split("/")[1]
        try:
            bus.check_camera_id(camera)
        except ValueError as exc:
            self._reject("frame", MessageError("camera", str(exc)), sample.key_expr)
            return
        payload = sample.payload.to_bytes()
        with self._lock:
            entry = self._camera(camera)
            entry.frame, entry.frame_at = payload, time.monotonic()

    # --- WebSocket listeners

    def listen(self, camera: str | None, loop: asyncio.AbstractEventLoop, person: int | None = None) -> PoseListener:
        """A WebSocket's listener of the poses of ``camera`` (None: every camera) and ``person`` (None: everyone)."""
        listener = PoseListener(camera, loop, self.websocket_queue, person)
        with self._lock:
            self._listeners.add(listener)
        return listener

    def refuse_websocket(self, origin: str) -> None:
        """Count (as rejected ``websocket_origin``) and log a WebSocket refused for its Origin."""
        with self._lock:
            self._rejected["websocket_origin"] += 1
        log.warning("gateway: refused a WebSocket from origin %r (not allowed: --allow-origin)", origin)

    def refuse_unauthorised(self, path: str, what: str) -> None:
        """Count (as rejected ``unauthorised``) and log a request refused for its token."""
        with self._lock:
            self._rejected["unauthorised"] += 1
        log.warning("gateway: refused a request for %s with %s (401)", path[:80], what)

    def unlisten(self, listener: PoseListener) -> None:
        with self._lock:
            self._listeners.discard(listener)
            self._websocket_dropped += listener.dropped

    # --- queries

    def _alive_by_camera(self) -> dict[str, collections.Counter[str]]:
        found: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)
        for service, instance in self._alive:
            camera = instance_camera(service, instance)
            if camera is not None:
                found[camera][service] += 1
        return found

    def cameras(self) -> list[str]:
        """Every camera known: the expected one, those with live services, poses or frames."""
        with self._lock:
            return sorted({self.camera, *self._alive_by_camera(), *self._cameras, *(k[0] for k in self._reported)})

    def pose_cameras(self) -> set[str]:
        """The cameras the gateway keeps poses for (at most :data:`MAX_CAMERAS`)."""
        with self._lock:
            return set(self._cameras)

    def camera_info(self, camera: str) -> schemas.CameraInfo:
        """What is known of ``camera``; KeyError when it is not known."""
        if camera not in self.cameras():
            raise KeyError(camera)
        depth = self._depth_info(camera)
        now = time.monotonic()
        with self._lock:
            alive = self._alive_by_camera().get(camera, collections.Counter())
            entry = self._cameras.get(camera)
            latest = entry.latest if entry else None
            return schemas.CameraInfo(
                camera=camera,
                services=dict(sorted(alive.items())),
                poses=entry.poses if entry else 0,
                pose_fps=entry.fps(now) if entry else None,
                last_seq=latest.seq if latest else None,
                last_pose_age_s=now - entry.latest_at if latest else None,
                has_person=latest.has_person if latest else None,
                people_tracked=sum(p.state == "tracked" for p in entry.people) if entry else 0,
                people_detected=sum(p.state == "detected" for p in entry.people) if entry else 0,
                depth=depth,
            )

    def latest_pose(self, camera: str, person: int | None = None) -> tuple[SkeletonPose | None, str | None]:
        """The newest pose of ``camera``'s main person (the nearest tracked), or of ``person``
        while the newest frame tracks them, and its JSON (None, None when there is none)."""
        with self._lock:
            entry = self._cameras.get(camera)
            if entry is None:
                return None, None
            if person is None:
                return entry.latest, entry.latest_json
            return entry.by_person.get(person, (None, None))

    def people(self, camera: str) -> schemas.PeopleInfo:
        """The people of ``camera``'s newest frame and its recent events; KeyError when the camera is not known."""
        if camera not in self.cameras():
            raise KeyError(camera)
        with self._lock:
            entry = self._cameras.get(camera)
            if entry is None:
                return schemas.PeopleInfo(camera=camera, seq=None, people=[], events=[])
            return schemas.PeopleInfo(
                camera=camera,
                seq=entry.frame_key[1] if entry.frame_key else None,
                people=[schemas.PersonInfo(**p.to_dict(), has_pose=p.id in entry.by_person) for p in entry.people],
                events=[schemas.EventInfo(seq=seq, **e.to_dict()) for seq, e in entry.events],
            )

    def _decoded_frame(self, camera: str) -> tuple[_Camera, bytes, FrameMessage, float] | None:
        """(state, payload, message, arrival) of the newest frame of ``camera`` (None: none, or
        it was malformed), decoded once per frame and outside the lock that the zenoh callbacks
        take."""
        with self._lock:
            entry = self._cameras.get(camera)
            if entry is None or entry.frame is None:
                return None
            payload, arrived, decoded = entry.frame, entry.frame_at, entry.decoded
        if decoded is not None and decoded[0] is payload:
            return entry, payload, decoded[1], arrived
        try:
            message = decode(payload, FrameMessage)
        except MessageError as exc:
            with self._lock:
                if entry.frame is payload:
                    entry.frame, entry.decoded = None, None
                self._rejected["frame"] += 1
            self._rejections_log.warning("gateway: rejected a frame message: %s", exc)
            return None
        with self._lock:
            if entry.frame is payload:
                entry.decoded = (payload, message)
        return entry, payload, message, arrived

    def _depth_info(self, camera: str) -> schemas.DepthInfo | None:
        """The newest frame's size, seq and age (None before one came)."""
        found = self._decoded_frame(camera)
        return None if found is None else _depth_info_of(found[2], found[3])

    def depth_png(self, camera: str) -> tuple[bytes, schemas.DepthInfo] | None:
        """The newest depth frame of ``camera`` as a colour-mapped PNG (None before one came).

        The frame is decoded and the PNG made outside the lock; the PNG is kept until a newer
        frame comes.
        """
        found = self._decoded_frame(camera)
        if found is None:
            return None
        entry, payload, frame, arrived = found
        info = _depth_info_of(frame, arrived)
        with self._lock:
            if entry.png is not None and entry.png[0] is payload:
                return entry.png[1], info
        png = render_depth_png(frame.depth)
        with self._lock:
            entry.png = (payload, png)
        return png, info

    def metrics(self) -> schemas.MetricsReport:
        """Per camera and stage: counts from the metrics messages, timings from the poses."""
        now = time.monotonic()
        cameras = self.cameras()
        with self._lock:
            alive = self._alive_by_camera()
            report = []
            for camera in cameras:
                entry = self._cameras.get(camera)
                stages = [
                    self._stage(camera, service, alive.get(camera, {}).get(service, 0), entry) for service in PIPELINE
                ]
                report.append(
                    schemas.CameraMetrics(
                        camera=camera,
                        stages=stages,
                        poses=entry.poses if entry else 0,
                        pose_fps=entry.fps(now) if entry else None,
                        latency_ms=percentiles(entry.latency) if entry else None,
                    )
                )
            dropped = self._websocket_dropped + sum(lst.dropped for lst in self._listeners)
            rejected = dict(self._rejected)
            if self._poses is not None and self._poses.stats["rejected"]:
                rejected["pose"] = self._poses.stats["rejected"]
            gateway = schemas.GatewayMetrics(
                rejected=dict(sorted(rejected.items())),
                websocket_clients=len(self._listeners),
                websocket_dropped=dropped,
                cameras_forgotten=self._forgotten,
            )
        return schemas.MetricsReport(window=self.window, cameras=report, gateway=gateway)

    def _stage(self, camera: str, service: str, instances: int, entry: _Camera | None) -> schemas.StageMetrics:
        reported = [r for (c, s, _), r in self._reported.items() if c == camera and s == service]
        counters: collections.Counter[str] = collections.Counter()
        reasons: collections.Counter[str] = collections.Counter()
        timings: dict[str, dict[str, float]] = {}
        rates = []
        for r in reported:
            counters.update(r.latest.counters)
            reasons.update(r.latest.rejected)
            for name, summary in r.latest.timings_ms.items():
                merged = timings.setdefault(name, {})
                for k, v in summary.items():
                    merged[k] = max(merged.get(k, -math.inf), v)
            rates.append(r.fps())
        known_rates = [f for f in rates if f is not None]
        received = {
            name.removesuffix("_received"): n for name, n in sorted(counters.items()) if name.endswith("_received")
        }
        latency = percentiles(entry.stage_ms[service]) if entry and service in STAGE_TIMINGS else None
        return schemas.StageMetrics(
            service=service,
            instances=instances,
            reporting=len(reported),
            frames=counters.get("published", 0),
            fps=sum(known_rates) if known_rates else None,
            latency_ms=latency,
            received=received,
            dropped=sum(n for name, n in counters.items() if name.endswith("_dropped")),
            dropped_warmup=sum(n for name, n in counters.items() if name.endswith("_dropped_warmup")),
            rejected=sum(reasons.values()),
            rejected_by_reason=dict(sorted(reasons.items())),
            counters=dict(sorted(counters.items())),
            reported_timings_ms=timings,
        )

    def health(self) -> schemas.Health:
        """Whether every required service has a live instance for every camera that should run."""
        status = self.zenoh_status()
        with self._lock:
            alive = self._alive_by_camera()
            instances = [
                schemas.ServiceInstance(service=s, instance=i, camera=instance_camera(s, i))
                for s, i in sorted(self._alive)
            ]
            # What live instances say of themselves (their latest metrics): camera -> "service/instance" -> problems.
            reported_problems: dict[str, dict[str, list[str]]] = collections.defaultdict(dict)
            reported_starting: dict[str, dict[str, str]] = collections.defaultdict(dict)
            for (camera, service, instance), r in self._reported.items():
                if (service, instance) not in self._alive:
                    continue
                if r.latest.problems:
                    reported_problems[camera][f"{service}/{instance}"] = list(r.latest.problems)
                if r.latest.starting:
                    reported_starting[camera][f"{service}/{instance}"] = r.latest.starting
        problems = (
            []
            if status == "connected"
            else [f"zenoh session {status}" + (f" ({self.open_error})" if self.open_error else "")]
        )
        cameras = []
        starting_problems: list[str] = []
        for camera in sorted(
            {self.camera}
            | {c for c, counts in alive.items() if any(counts.get(s) for s in PIPELINE)}
            | set(reported_problems)
            | set(reported_starting)
        ):
            counts = alive.get(camera, collections.Counter())
            missing = [s for s in self.require if not counts.get(s)]
            if missing:
                problems.append(f"camera {camera}: no live {', '.join(missing)} service")
            unhealthy = reported_problems.get(camera, {})
            for instance, said in sorted(unhealthy.items()):
                problems.extend(f"camera {camera}: {instance.split('/')[0]}: {p}" for p in said)
            starting = reported_starting.get(camera, {})
            starting_problems.extend(
                f"camera {camera}: {instance.split('/')[0]} starting ({said})"
                for instance, said in sorted(starting.items())
            )
            cameras.append(
                schemas.CameraHealth(
                    camera=camera,
                    alive=dict(sorted(counts.items())),
                    missing=missing,
                    unhealthy=dict(sorted(unhealthy.items())),
                    starting=dict(sorted(starting.items())),
                )
            )
        return schemas.Health(
            status="unavailable" if problems else "starting" if starting_problems else "ok",
            zenoh=status,
            required=list(self.require),
            cameras=cameras,
            instances=instances,
            problems=problems + starting_problems,
        )
