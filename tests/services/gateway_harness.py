"""Helpers of the gateway, client, OSC and viewer tests: a gateway process on a free port,
synthetic messages, and service liveliness tokens declared by the test.

The messages are made here (a moving stick figure, a depth image with a box in it), not
derived from the reference data; they go through a real router to real processes.
"""

from __future__ import annotations

import dataclasses
import math

import httpx
import numpy as np
import zenoh
from service_harness import START_TIMEOUT_S, Network, Processes, free_port, wait_until

from depthpose import bus
from depthpose.camera import Intrinsics
from depthpose.messages import NO_PERSON, FrameMessage, MetricsMessage, PersonInView, PoseMessage, encode
from depthpose.skeleton import JOINT_INDEX, JOINT_NAMES, N_JOINTS

#: The stick figure at rest: metres, camera frame (+X to the camera's left), facing the camera
#: 2.5 m away, so the person's left side has negative X.
_REST = {
    "HipCenter": (0.0, 0.0, 2.5),
    "Spine": (0.0, 0.25, 2.5),
    "ShoulderCenter": (0.0, 0.5, 2.5),
    "Head": (0.0, 0.72, 2.5),
    "ShoulderLeft": (-0.18, 0.45, 2.5),
    "ElbowLeft": (-0.21, 0.18, 2.5),
    "WristLeft": (-0.23, -0.05, 2.5),
    "HandLeft": (-0.23, -0.13, 2.5),
    "ShoulderRight": (0.18, 0.45, 2.5),
    "ElbowRight": (0.21, 0.18, 2.5),
    "WristRight": (0.23, -0.05, 2.5),
    "HandRight": (0.23, -0.13, 2.5),
    "HipLeft": (-0.1, -0.05, 2.5),
    "KneeLeft": (-0.1, -0.45, 2.5),
    "AnkleLeft": (-0.1, -0.85, 2.5),
    "FootLeft": (-0.1, -0.9, 2.38),
    "HipRight": (0.1, -0.05, 2.5),
    "KneeRight": (0.1, -0.45, 2.5),
    "AnkleRight": (0.1, -0.85, 2.5),
    "FootRight": (0.1, -0.9, 2.38),
}
REST_JOINTS = np.array([_REST[n] for n in JOINT_NAMES], dtype=np.float64)
_RIGHT_ARM = [JOINT_INDEX[n] for n in ("ElbowRight", "WristRight", "HandRight")]

#: Per-stage timings of the synthetic poses (ms), before the per-frame variation.
BASE_TIMINGS = {"prep": 2.0, "extrema": 1.0, "lookup": 0.5, "local_opt": 6.0, "voting": 0.5}


def waving_joints(seq: int) -> np.ndarray:
    """(20, 3) float64: the stick figure with its right arm turned up by ``seq * 9`` degrees."""
    joints = REST_JOINTS.copy()
    angle = math.radians((seq * 9) % 180)
    c, s = math.cos(angle), math.sin(angle)
    shoulder = joints[JOINT_INDEX["ShoulderRight"]]
    for j in _RIGHT_ARM:
        dx, dy = joints[j, 0] - shoulder[0], joints[j, 1] - shoulder[1]
        joints[j, 0] = shoulder[0] + c * dx - s * dy
        joints[j, 1] = shoulder[1] + s * dx + c * dy
    return joints


def timings(seq: int) -> dict[str, float]:
    """Stage timings that vary with ``seq`` (so the percentiles differ)."""
    found = {k: v * (1.0 + 0.1 * (seq % 10)) for k, v in BASE_TIMINGS.items()}
    found["total"] = sum(found.values())
    found["hypothesis_wait"] = 0.0
    return found


def pose_message(
    camera: str,
    seq: int,
    *,
    has_person: bool = True,
    stream: int = 7,
    t_capture_ns: int = 1_700_000_000_000_000_000,
    person: int = 1,
    people: tuple[PersonInView, ...] | None = None,
    offset_m: float = 0.0,
) -> PoseMessage:
    """A synthetic pose message of frame ``seq`` (NaN joints without a person) of ``person``
    (``offset_m`` to the camera's left of the waving pose), who is the one tracked person in view
    unless ``people`` says who is."""
    t_capture = t_capture_ns + seq * 33_333_333
    joints = waving_joints(seq) + [offset_m, 0.0, 0.0] if has_person else np.full((N_JOINTS, 3), np.nan)
    if people is None:
        people = (PersonInView(person, "tracked", tuple(map(float, joints[1]))),) if has_person else ()
    states = (
        tuple("inferred" if name == "HandLeft" else "tracked" for name in JOINT_NAMES)
        if has_person
        else ("not_tracked",) * N_JOINTS
    )
    return PoseMessage(
        camera=camera,
        stream=stream,
        seq=seq,
        t_capture_ns=t_capture,
        t_pose_ns=t_capture + 12_000_000 + seq * 100_000,
        latency_ms=12.0 + seq * 0.1,
        has_person=has_person,
        joints=joints,
        states=states,
        winner="local" if has_person else "none",
        local_only=False,
        carried=has_person,
        pose=None,
        view_angle=0.25 if has_person else math.nan,
        extrema=joints[[3, 7, 11, 15, 19]] if has_person else np.zeros((0, 3)),
        scores={"local": (0.01, 0.02)} if has_person else {},
        timings_ms=timings(seq),
        note="" if has_person else "no person in view",
        person=person if has_person else NO_PERSON,
        people=people,
    )


#: The sensor noise of :func:`noisy_still_pose` (metres, per coordinate).
STILL_NOISE_M = 0.005


def noisy_still_pose(camera: str, seq: int, **kwargs) -> PoseMessage:
    """The pose of frame ``seq`` of a person standing still (the rest joints) whose joints jitter
    by sensor noise (:data:`STILL_NOISE_M`, the same for the same ``seq``)."""
    noise = np.random.default_rng(seq).normal(0.0, STILL_NOISE_M, REST_JOINTS.shape)
    return dataclasses.replace(pose_message(camera, seq, **kwargs), joints=REST_JOINTS + noise)


def jitter_m(positions: np.ndarray) -> float:
    """Mean frame-to-frame motion of a joint ((T, 20, 3) positions), metres per frame."""
    return float(np.linalg.norm(np.diff(positions, axis=0), axis=2).mean())


INTRINSICS = Intrinsics(fx=100.0, fy=100.0, cx=40.0, cy=30.0, width=80, height=60)


def frame_message(camera: str, seq: int) -> FrameMessage:
    """A depth frame: a wall at 4 m, a box at 2 m that moves with ``seq``, a hole of no reading."""
    depth = np.full((INTRINSICS.height, INTRINSICS.width), 4000, dtype=np.uint16)
    left = 10 + seq % 40
    depth[15:45, left : left + 20] = 2000
    depth[:5, :5] = 0
    return FrameMessage(
        camera=camera, stream=7, seq=seq, t_capture_ns=1_700_000_000_000_000_000, intrinsics=INTRINSICS, depth=depth
    )


def person_frame(camera: str, seq: int) -> FrameMessage:
    """A depth frame of the SR4000 size showing the stick figure of :func:`waving_joints`:
    thick bones at the joints' depth before a wall at 4.5 m."""
    import cv2

    from depthpose.camera import SR4000
    from depthpose.skeleton import BONES

    depth = np.full(SR4000.shape, 4500, dtype=np.uint16)
    joints = waving_joints(seq)
    px = np.rint(SR4000.project(joints)).astype(int)
    for parent, child in BONES:
        mm = int(1000 * (joints[parent, 2] + joints[child, 2]) / 2)
        cv2.line(depth, tuple(px[parent]), tuple(px[child]), mm, thickness=9)
    cv2.circle(depth, tuple(px[JOINT_INDEX["Head"]]), 11, int(1000 * joints[3, 2]), thickness=-1)
    return FrameMessage(
        camera=camera, stream=7, seq=seq, t_capture_ns=1_700_000_000_000_000_000, intrinsics=SR4000, depth=depth
    )


def metrics_message(
    camera: str,
    service: str,
    instance: str,
    *,
    published: int,
    uptime_s: float,
    dropped: int = 0,
    rejected: dict[str, int] | None = None,
) -> MetricsMessage:
    rejected = rejected or {}
    return MetricsMessage(
        service=service,
        instance=instance,
        camera=camera,
        pid=1,
        uptime_s=uptime_s,
        counters={
            "published": published,
            "frame_received": published + dropped,
            "frame_dropped": dropped,
            "frame_rejected": sum(rejected.values()),
        },
        rejected=rejected,
        timings_ms={"features": {"n": 10.0, "p50": 3.0, "p99": 5.0}},
    )


class Publishers:
    """BLOCK publishers of the test's session, one per key."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._publishers: dict[str, zenoh.Publisher] = {}

    def _publisher(self, key: str) -> zenoh.Publisher:
        if key not in self._publishers:
            self._publishers[key] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK
            )
        return self._publishers[key]

    def put(self, key: str, payload: bytes) -> None:
        self._publisher(key).put(payload)

    def wait_matched(self, key: str, timeout: float = 10.0) -> None:
        """Block until a subscriber is routed to ``key`` (a new subscriber's declaration takes time to arrive)."""
        publisher = self._publisher(key)
        wait_until(lambda: publisher.matching_status.matching, timeout, f"a subscriber on {key}")

    def pose(self, message: PoseMessage) -> None:
        self.put(bus.pose_key(message.camera), encode(message))

    def frame(self, message: FrameMessage) -> None:
        self.put(bus.frame_key(message.camera), encode(message))

    def metrics(self, message: MetricsMessage) -> None:
        self.put(bus.metrics_key(message.camera, message.service, message.instance), encode(message))

    def close(self) -> None:
        for publisher in self._publishers.values():
            publisher.undeclare()
        self._publishers.clear()


class Tokens:
    """Liveliness tokens standing in for service instances (``<camera>.test.<n>``)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.tokens: dict[tuple[str, str], zenoh.LivelinessToken] = {}
        self._next = 1

    def up(self, service: str, camera: str) -> str:
        instance = f"{camera}.test.{self._next}"
        self._next += 1
        self.tokens[(service, instance)] = self.session.liveliness().declare_token(bus.alive_key(service, instance))
        return instance

    def down(self, service: str, instance: str) -> None:
        self.tokens.pop((service, instance)).undeclare()

    def close(self) -> None:
        for token in self.tokens.values():
            token.undeclare()
        self.tokens.clear()


class Gateway:
    """A ``depthpose service gateway`` process on a free port of 127.0.0.1, and an HTTP client."""

    def __init__(
        self, processes: Processes, network: Network, *args: str, camera: str = "gw", name: str = "gateway"
    ) -> None:
        self.port = free_port()
        self.camera = camera
        self.network = network
        self.base_url = f"http://127.0.0.1:{self.port}"
        self.process = processes.start(
            name,
            "service",
            "gateway",
            "--connect",
            network.endpoint,
            "--camera-id",
            camera,
            "--port",
            str(self.port),
            *args,
        )
        self.http = httpx.Client(base_url=self.base_url, timeout=10.0)
        wait_until(self._ready, START_TIMEOUT_S, "the gateway's HTTP server and zenoh subscriptions", poll_s=0.2)

    def _ready(self) -> bool:
        if self.process.poll() is not None:
            raise AssertionError(f"the gateway exited with {self.process.returncode}")
        try:
            self.http.get("/health")
        except httpx.TransportError:
            return False
        return bool(bus.alive_instances(self.network.session, "gateway"))  # declared after its subscribers

    def get(self, path: str, **kwargs) -> httpx.Response:
        return self.http.get(path, **kwargs)

    def ws_url(self, query: str = "") -> str:
        return f"ws://127.0.0.1:{self.port}/ws/pose{query}"

    def close(self) -> None:
        self.http.close()


def start_network_and_gateway(log_dir, *gateway_args: str, camera: str = "gw"):
    """(processes, network, gateway, publishers, tokens) for a test module; close with :func:`stop`."""
    processes = Processes(log_dir, None)
    try:
        network = Network(processes)
        gateway = Gateway(processes, network, *gateway_args, camera=camera)
    except BaseException:
        processes.stop_all()
        raise
    return processes, network, gateway, Publishers(network.session), Tokens(network.session)


def stop(processes, network, gateway, publishers, tokens) -> None:
    publishers.close()
    tokens.close()
    gateway.close()
    network.close()
    processes.stop_all()
