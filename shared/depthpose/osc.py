"""An OSC bridge for interaction tools (TouchDesigner, Processing, Max): poses as
OSCeleton-style messages over UDP.

The messages are OSCeleton's (Sensebloom, 2010), which many sketches and patches read:

==============  ==========  ======================================================
address         type tags   meaning
==============  ==========  ======================================================
``/new_user``   ``i``       a person came into a camera's view (user id)
``/new_skel``   ``i``       their skeleton is tracked (with their first pose:
                            depthpose needs no calibration pose)
``/lost_user``  ``i``       the person left, or the camera's poses stopped
``/joint``      ``sifff``   joint name, user id, x, y, z; one per tracked or
                            inferred joint of every pose
==============  ==========  ======================================================

As in OSCeleton, the joints of one pose travel in one bundle (time tag "immediately") and
each event in a bundle of its own; ``bundle=False`` sends every message as a datagram.
Users are numbered as OSCeleton (NiTE) numbers them: each person in view of any camera (a
depthpose person id of a camera) is given the smallest user number free at the time (1, 2, ...),
which is theirs until they are lost and may then be another's.  A person seen but not tracked
(more than ``--max-people``) is announced by ``/new_user`` and sends no joints; ``/new_skel``
comes with their first pose.

Coordinates (:data:`COORDINATES`): ``normalised`` is OSCeleton's default mapping of
millimetres, ``x = (1280 - X) / 2560``, ``y = (1280 - Y) / 2560``, ``z = Z * 7.8125 / 10000``:
x grows left to right across the depth image, y top to bottom, z with the distance (about
0-1, 0-1 and 0-7 in a room).  ``raw`` sends metres in the depthpose camera frame (+X to the
camera's left, +Y up, +Z forward).

The OSC 1.0 encoding and the UDP client are python-osc's (``pip install 'depthpose[osc]'``);
this module only maps poses to OSCeleton's addresses and type tags (``s``, ``i``, ``f``: int32
and float32, never python-osc's guess of int64 or a boolean tag).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

try:
    from pythonosc.osc_bundle import OscBundle
    from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
    from pythonosc.osc_message import OscMessage
    from pythonosc.osc_message_builder import OscMessageBuilder
    from pythonosc.udp_client import UDPClient
except ModuleNotFoundError as exc:  # `pip install depthpose` alone: say what to install
    raise ModuleNotFoundError(
        f"depthpose.osc needs the osc extra: pip install 'depthpose[osc]' (missing: {exc.name})", name=exc.name
    ) from exc

from depthpose.client import SkeletonPose
from depthpose.messages import NO_PERSON

log = logging.getLogger(__name__)

#: OSCeleton's name of each depthpose (Kinect SDK) joint; "l_" is the person's left.
OSCELETON_NAMES: dict[str, str] = {
    "HipCenter": "waist",
    "Spine": "torso",
    "ShoulderCenter": "neck",
    "Head": "head",
    "ShoulderLeft": "l_shoulder",
    "ElbowLeft": "l_elbow",
    "WristLeft": "l_wrist",
    "HandLeft": "l_hand",
    "ShoulderRight": "r_shoulder",
    "ElbowRight": "r_elbow",
    "WristRight": "r_wrist",
    "HandRight": "r_hand",
    "HipLeft": "l_hip",
    "KneeLeft": "l_knee",
    "AnkleLeft": "l_ankle",
    "FootLeft": "l_foot",
    "HipRight": "r_hip",
    "KneeRight": "r_knee",
    "AnkleRight": "r_ankle",
    "FootRight": "r_foot",
}

COORDINATES: tuple[str, ...] = ("normalised", "raw")


# ----------------------------------------------------------------------------- OSC 1.0 (python-osc)


def osc_message(address: str, *args: int | float | str) -> OscMessage:
    """One OSC message: ``address`` (starts with ``/``) and int32, float32 or string arguments."""
    if not address.startswith("/"):
        raise ValueError(f"`address` must start with '/', got {address!r}")
    builder = OscMessageBuilder(address)
    for arg in args:
        if isinstance(arg, bool) or not isinstance(arg, (int, float, str)):
            raise TypeError(f"OSC arguments are int, float or str, got {type(arg).__name__}")
        tag = "s" if isinstance(arg, str) else "i" if isinstance(arg, int) else "f"
        builder.add_arg(arg, tag)
    return builder.build()


def osc_bundle(messages: Sequence[OscMessage]) -> OscBundle:
    """An OSC bundle of messages, time tag "immediately"."""
    builder = OscBundleBuilder(IMMEDIATELY)
    for message in messages:
        builder.add_content(message)
    return builder.build()


def encode_message(address: str, *args: int | float | str) -> bytes:
    """The datagram of :func:`osc_message`."""
    return osc_message(address, *args).dgram


def encode_bundle(messages: Sequence[bytes]) -> bytes:
    """An OSC bundle of encoded messages, time tag "immediately"."""
    return osc_bundle([OscMessage(m) for m in messages]).dgram


# ----------------------------------------------------------------------------- poses -> OSC


def osc_coordinates(position: tuple[float, float, float], coordinates: str = "normalised") -> tuple[float, ...]:
    """x, y, z of a camera-frame position in metres, mapped as ``coordinates`` says."""
    x, y, z = position
    if coordinates == "raw":
        return (x, y, z)
    if coordinates != "normalised":
        raise ValueError(f"`coordinates` must be one of {', '.join(COORDINATES)}, got {coordinates!r}")
    return ((1280.0 - 1000.0 * x) / 2560.0, (1280.0 - 1000.0 * y) / 2560.0, 1000.0 * z * 7.8125 / 10000.0)


@dataclass(frozen=True)
class OscSettings:
    """How poses become OSC packets."""

    coordinates: str = "normalised"
    bundle: bool = True  # the joints of a pose in one bundle (OSCeleton does)
    #: A camera whose poses stop for this long loses its user (seconds).
    lost_after_s: float = 1.0
    #: Joints in these states are sent (OSCeleton leaves out joints it is unsure of).
    states: tuple[str, ...] = ("tracked", "inferred")

    def __post_init__(self) -> None:
        if self.coordinates not in COORDINATES:
            raise ValueError(f"`coordinates` must be one of {', '.join(COORDINATES)}, got {self.coordinates!r}")
        if not self.lost_after_s > 0:
            raise ValueError(f"`lost_after_s` must be > 0, got {self.lost_after_s!r}")


class OscBridge:
    """Turns the poses of any number of cameras into OSCeleton messages sent to ``target``.

    :meth:`handle` a pose as it arrives and call :meth:`check_lost` now and then (the
    caller's clock, seconds): both send at once.

    Parameters
    ----------
    target : (host, port)
        Where the UDP datagrams go.
    settings : OscSettings
    """

    def __init__(self, target: tuple[str, int], *, settings: OscSettings = OscSettings()) -> None:
        self.target = target
        self.settings = settings
        self._client = UDPClient(target[0], target[1])  # resolves the host (IPv4 or IPv6) now
        self._users: dict[tuple[str, int], int] = {}  # (camera, person id) -> user number
        self._tracked: dict[tuple[str, int], float] = {}  # (camera, person) -> when their pose last came
        self._frames: dict[str, tuple[int, int]] = {}  # camera -> (stream, seq) of its newest frame
        self.sent = 0

    def user(self, camera: str, person: int = 1) -> int:
        """The user number of ``person`` of ``camera``: the smallest free one the first time."""
        key = (camera, person)
        if key not in self._users:
            taken = set(self._users.values())
            self._users[key] = next(n for n in range(1, len(taken) + 2) if n not in taken)
        return self._users[key]

    def packets(self, pose: SkeletonPose, now: float) -> list[bytes]:
        """The datagrams a pose makes at time ``now``; updates who is tracked."""
        return [p.dgram for p in self._contents(pose, now)]

    def _contents(self, pose: SkeletonPose, now: float) -> list[OscMessage | OscBundle]:
        events: list[OscMessage] = []
        if self._frames.get(pose.camera) != (pose.stream, pose.seq):  # the frame's events, once
            self._frames[pose.camera] = (pose.stream, pose.seq)
            for event in pose.events:
                key = (pose.camera, event.person)
                if event.kind == "appeared" and key not in self._users:
                    events.append(osc_message("/new_user", self.user(*key)))
                elif event.kind == "untracked":
                    self._tracked.pop(key, None)
                elif event.kind == "lost" and key in self._users:
                    events.append(self._lose(key))
            if pose.people:  # anyone the frame no longer lists is gone (a lost event missed)
                listed = {p.id for p in pose.people}
                gone = [k for k in self._users if k[0] == pose.camera and k[1] not in listed]
                events += [self._lose(k) for k in gone]
        key = (pose.camera, pose.person if pose.person != NO_PERSON else 1)  # (1: a sender of one person)
        if pose.has_person:
            if key not in self._users:
                events.append(osc_message("/new_user", self.user(*key)))
            if key not in self._tracked:
                events.append(osc_message("/new_skel", self._users[key]))
            self._tracked[key] = now
        elif pose.person == NO_PERSON:  # no one tracked: the camera's people are gone
            events += [self._lose(k) for k in [k for k in self._users if k[0] == pose.camera]]
        joints = [
            osc_message(
                "/joint",
                OSCELETON_NAMES[j.name],
                self._users[key],
                *osc_coordinates(j.position, self.settings.coordinates),
            )
            for j in pose.joints
            if pose.has_person and j.position is not None and j.state in self.settings.states
        ]
        return self._pack(events, joints)

    def _lose(self, key: tuple[str, int]) -> OscMessage:
        """``/lost_user`` of a user, who is forgotten (their number free again)."""
        self._tracked.pop(key, None)
        return osc_message("/lost_user", self._users.pop(key))

    def _pack(self, events: list[OscMessage], joints: list[OscMessage]) -> list[OscMessage | OscBundle]:
        if not self.settings.bundle:
            return [*events, *joints]
        bundles: list[OscMessage | OscBundle] = [osc_bundle([e]) for e in events]
        return bundles + ([osc_bundle(joints)] if joints else [])

    def handle(self, pose: SkeletonPose, now: float) -> None:
        """Send what ``pose`` makes."""
        self._send(self._contents(pose, now))

    def check_lost(self, now: float) -> None:
        """Send ``/lost_user`` for every tracked person whose poses stopped for ``lost_after_s``."""
        lost = [k for k, seen in self._tracked.items() if now - seen > self.settings.lost_after_s]
        for camera, person in lost:
            log.info(
                "osc: camera %s sent no pose of person %d for %.1f s; user %d lost",
                camera,
                person,
                self.settings.lost_after_s,
                self._users[(camera, person)],
            )
        self._send(self._pack([self._lose(k) for k in lost], []))

    def _send(self, packets: Sequence[OscMessage | OscBundle]) -> None:
        for packet in packets:
            try:
                self._client.send(packet)
                self.sent += 1
            except OSError as exc:  # nobody listens (ICMP unreachable) or the network is down
                log.debug("osc: sending to %s failed: %s", self.target, exc)

    def close(self) -> None:
        self._client.close()

    def __enter__(self) -> OscBridge:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def parse_target(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6) as (host, port)."""
    host, sep, port = text.rpartition(":")
    host = host.removeprefix("[").removesuffix("]")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"`target` must be HOST:PORT with a port 1-65535, got {text!r}")
    return host, int(port)
