"""The messages the services exchange over Zenoh: schema, encoding and validation.

Every message is a msgpack map with two header keys, ``schema`` (:data:`SCHEMA_VERSION`)
and ``type`` (``frame``, ``background``, ``features``, ``hypothesis``, ``pose``,
``metrics``), then its fields.  Arrays travel as maps ``{"dtype": "<u2", "shape": [H, W],
"data": <bytes>}``: the raw little-endian bytes in C order.  Nothing is pickled and nothing
but msgpack's plain types is accepted (no extension types).

:func:`decode` validates everything it returns: a payload that does not parse, has another
schema version, lacks a field, or holds an array of the wrong dtype, shape or size raises
:class:`MessageError`, whose ``reason`` (one of :data:`REASONS`) is what the services count.
The pose message is the public one (game clients, the gateway): ``docs/messages.md``
specifies every message field by field for clients in other languages.

This module is the wire layer: its types are its own (plain frozen dataclasses of numpy
arrays and numbers) and it imports nothing of the tracker, so that a game client needs only
numpy, msgpack and zenoh.  The library converts its results to and from these
types at its edge (:mod:`depthpose.tracker.wire`).

Frames of one capture run share a ``stream`` id (a new one when capture restarts) and
carry increasing ``seq`` numbers; every downstream message repeats ``camera``, ``stream``,
``seq`` and ``t_capture_ns`` of the frame it derives from, so stages match them up.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, Self, TypeVar

import msgpack
import numpy as np

from depthpose.camera import Intrinsics
from depthpose.orientations import Orientations
from depthpose.skeleton import N_JOINTS, TRACKING_STATES

#: The version of this schema (what :func:`encode` writes).  Version 2 added the pose's
#: ``orientations``; version 3 several people: the pose's ``person``, ``people`` and ``events``,
#: and features and hypotheses per person.
SCHEMA_VERSION = 3
#: The versions :func:`decode` reads; a message of another is rejected (reason ``schema``).  A
#: version 1 pose has no ``orientations`` (None); a version 1 or 2 pose is of person 1 (0 without
#: a person) and lists no people.
READABLE_SCHEMAS: tuple[int, ...] = (1, 2, 3)
#: The oldest version read per message type, where it is newer than the oldest of all: the
#: features and hypothesis messages of version 3 hold several people, in another layout.
OLDEST_SCHEMA: dict[str, int] = {"features": 3, "hypothesis": 3}

#: Why a message is rejected: ``malformed`` (not a msgpack map, too large), ``schema``
#: (missing or other schema version), ``type`` (another message type than expected),
#: ``field`` (a field missing, of the wrong type or out of range), ``array`` (wrong dtype,
#: shape or byte count), ``camera`` (the camera named in the message is not the one of the
#: key it came on; checked by the receiving service).
REASONS: tuple[str, ...] = ("malformed", "schema", "type", "field", "array", "camera")

#: Larger payloads are rejected unread (bytes): a 640x480 float32 image is 1.2 MB.
MAX_MESSAGE_BYTES = 32 * 1024 * 1024

#: Winners a pose message may name (the tracker's hypotheses, "none" without a person).
WINNERS: tuple[str, ...] = ("local", "database", "none")

#: At most this many geodesic extrema travel with a frame (the tracker's vote uses 20,
#: ``depthpose.tracker.tracker.N_VOTING_EXTREMA``; a test checks that they agree).
MAX_EXTREMA = 20

#: No depth camera reads farther than this (metres): a features message whose cloud, extrema or
#: centroid lie farther, or whose depth image holds a depth outside [0, this] (or NaN), is rejected
#: (reason ``field``).  The tracker's kernels index pixels by these values: a finite but absurd one
#: (a flipped exponent bit: 3e37 m) made fusion read out of bounds and crash (``bench faults``).
MAX_RANGE_M = 100.0
#: Nor nearer than this (metres): body points (``cloud``) nearer are rejected.  A point a few
#: micrometres before the lens projects to a radius of millions of pixels, and a kernel searching
#: rings of pixels around it ran for ever (fusion hung, ``bench faults``).
MIN_RANGE_M = 0.05
#: A focal length above this many times the image's larger side (a field of view under 6 degrees)
#: is no depth camera's; one from a flipped exponent bit made the same search run for ever.
MAX_FOCAL_PER_SIDE = 10.0

_LIMITS: dict[str, Any] = {"max_str_len": 1 << 16, "max_array_len": 1 << 12, "max_map_len": 1 << 10, "max_ext_len": 0}


class MessageError(ValueError):
    """A payload that is not a valid message; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


# ----------------------------------------------------------------------------- wire helpers


def pack_array(array: np.ndarray, dtype: str) -> dict:
    """The wire form of an array: ``{"dtype", "shape", "data"}``, little-endian, C order.

    ``dtype`` is the little-endian type string the schema fixes for the field (``"<u2"``,
    ``"<f4"``, ``"<f8"``); the array is converted to it.
    """
    data = np.ascontiguousarray(array, dtype=np.dtype(dtype))
    return {"dtype": dtype, "shape": list(data.shape), "data": data.tobytes()}


def unpack_array(wire: Any, name: str, dtype: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """The array of a wire map, checked: ``dtype`` exactly, ``shape`` (None = any length).

    The result is a read-only view of the payload's bytes.
    """
    if not isinstance(wire, dict) or set(wire) != {"dtype", "shape", "data"}:
        raise MessageError("array", f"`{name}` must be a map of dtype, shape and data")
    if wire["dtype"] != dtype:
        raise MessageError("array", f"`{name}` must have dtype {dtype}, got {wire['dtype']!r}")
    got = wire["shape"]
    if (
        not isinstance(got, list)
        or len(got) != len(shape)
        or not all(type(n) is int and n >= 0 for n in got)
        or any(want is not None and n != want for n, want in zip(got, shape))
    ):
        expected = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise MessageError("array", f"`{name}` must have shape {expected}, got {got!r}")
    data = wire["data"]
    itemsize = np.dtype(dtype).itemsize
    if not isinstance(data, bytes) or len(data) != math.prod(got) * itemsize:
        size = len(data) if isinstance(data, bytes) else type(data).__name__
        raise MessageError("array", f"`{name}` of shape {got} needs {math.prod(got) * itemsize} bytes, got {size}")
    return np.frombuffer(data, dtype=dtype).reshape(got)


def _get(m: dict, name: str, kinds: type | tuple[type, ...]) -> Any:
    if name not in m:
        raise MessageError("field", f"`{name}` is missing")
    value = m[name]
    # bool is an int in Python: an int field must not accept True.
    if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in _as_tuple(kinds)):
        names = "/".join(k.__name__ for k in _as_tuple(kinds))
        raise MessageError("field", f"`{name}` must be {names}, got {type(value).__name__}")
    return value


def _as_tuple(kinds: type | tuple[type, ...]) -> tuple[type, ...]:
    return kinds if isinstance(kinds, tuple) else (kinds,)


def _int(m: dict, name: str, *, minimum: int = 0) -> int:
    value = _get(m, name, int)
    if value < minimum:
        raise MessageError("field", f"`{name}` must be >= {minimum}, got {value}")
    return value


def _float(m: dict, name: str, *, finite: bool = True) -> float:
    value = float(_get(m, name, (float, int)))
    if finite and not math.isfinite(value):
        raise MessageError("field", f"`{name}` must be finite, got {value}")
    return value


def _str(m: dict, name: str, choices: tuple[str, ...] | None = None) -> str:
    value = _get(m, name, str)
    if choices is not None and value not in choices:
        raise MessageError("field", f"`{name}` must be one of {', '.join(choices)}, got {value!r}")
    return value


def _float_map(m: dict, name: str) -> dict[str, float]:
    value = _get(m, name, dict)
    if not all(
        isinstance(k, str) and isinstance(v, (float, int)) and not isinstance(v, bool) for k, v in value.items()
    ):
        raise MessageError("field", f"`{name}` must map names to numbers")
    return {k: float(v) for k, v in value.items()}


def _intrinsics_to_wire(intrinsics: Intrinsics) -> dict:
    return intrinsics.to_dict()


def _intrinsics_from_wire(m: dict) -> Intrinsics:
    wire = _get(m, "intrinsics", dict)
    try:
        intrinsics = Intrinsics(
            fx=_float(wire, "fx"),
            fy=_float(wire, "fy"),
            cx=_float(wire, "cx"),
            cy=_float(wire, "cy"),
            width=_int(wire, "width", minimum=1),
            height=_int(wire, "height", minimum=1),
        )
        side = max(intrinsics.width, intrinsics.height)
        if max(intrinsics.fx, intrinsics.fy) > MAX_FOCAL_PER_SIDE * side:
            raise MessageError("field", f"focal lengths over {MAX_FOCAL_PER_SIDE:g} x {side} px are no depth camera's")
        if not (0 <= intrinsics.cx <= intrinsics.width and 0 <= intrinsics.cy <= intrinsics.height):
            raise MessageError("field", "the principal point must lie in the image")
        return intrinsics
    except ValueError as exc:
        if isinstance(exc, MessageError):
            raise MessageError(exc.reason, f"`intrinsics`: {exc.detail}") from None
        raise MessageError("field", f"`intrinsics`: {exc}") from None


@dataclass(frozen=True, slots=True)
class JointRotations:
    """A full pose on the wire: the root position and the 20 joint rotations.

    ``rotations[0]`` is the root's orientation in the camera frame, ``rotations[j]`` joint
    ``j``'s local rotation of the bone from its parent (see :mod:`depthpose.skeleton`).
    """

    root_position: np.ndarray  # (3,) float64 metres, the HipCenter in the camera frame
    rotations: np.ndarray  # (20, 3, 3) float64 rotation matrices


def _pose_to_wire(pose: JointRotations | None) -> dict | None:
    if pose is None:
        return None
    return {"root_position": pack_array(pose.root_position, "<f8"), "rotations": pack_array(pose.rotations, "<f8")}


def _optional_bone_scales(m: dict) -> np.ndarray | None:
    """The optional ``bone_scales`` (20,) of a pose message: finite and positive."""
    if m.get("bone_scales") is None:
        return None
    scales = unpack_array(m["bone_scales"], "bone_scales", "<f8", (N_JOINTS,))
    if not (np.all(np.isfinite(scales)) and np.all(scales > 0)):
        raise MessageError("field", "`bone_scales` must be finite and positive")
    return scales


def _optional_pose_from_wire(m: dict, name: str) -> JointRotations | None:
    return None if _get(m, name, (dict, type(None))) is None else _pose_from_wire(m, name)


#: How far ``R R^T`` of a rotation on the wire may be from the identity (largest entry): the
#: tracker's rotations are orthonormal to ~1e-12; a scaled or sheared matrix is not one.
ROTATION_TOLERANCE = 1e-4


def _pose_from_wire(m: dict, name: str) -> JointRotations:
    wire = _get(m, name, dict)
    root = unpack_array(wire.get("root_position"), f"{name}.root_position", "<f8", (3,))
    rotations = unpack_array(wire.get("rotations"), f"{name}.rotations", "<f8", (N_JOINTS, 3, 3))
    if not np.isfinite(root).all():
        raise MessageError("field", f"`{name}` must be finite")
    return JointRotations(root.copy(), _rotations_from_wire(rotations, f"{name}.rotations"))


def _rotations_from_wire(rotations: np.ndarray, name: str) -> np.ndarray:
    """A copy of (n, 3, 3) ``rotations`` checked to be rotations (finite, R R^T = I, det +1)."""
    if not np.isfinite(rotations).all():
        raise MessageError("field", f"`{name}` must be finite")
    off = np.abs(np.einsum("jab,jcb->jac", rotations, rotations) - np.eye(3)).max(axis=(1, 2))
    if (off > ROTATION_TOLERANCE).any() or (np.linalg.det(rotations) < 0).any():
        bad = int(np.argmax((off > ROTATION_TOLERANCE) | (np.linalg.det(rotations) < 0)))
        raise MessageError("field", f"`{name}[{bad}]` is not a rotation (R R^T = I, det R = +1)")
    return rotations.copy()


#: The largest offset of a joint from its pivot (metres): the Kinect SDK's are under 0.2 m.
MAX_JOINT_OFFSET_M = 1.0
#: The longest bone (metres).
MAX_BONE_M = 2.0


def _orientations_to_wire(o: Orientations | None) -> dict | None:
    if o is None:
        return None
    return {
        "absolute": pack_array(o.absolute, "<f8"),
        "hierarchical": pack_array(o.hierarchical, "<f8"),
        "bone_lengths": pack_array(o.bone_lengths, "<f8"),
        "joint_offsets": pack_array(o.joint_offsets, "<f8"),
    }


def _optional_orientations(m: dict, pose: JointRotations | None) -> Orientations | None:
    """The ``orientations`` of a pose message (version 2): nil, or a map of four arrays that
    goes with ``pose`` (its root position is the root's pivot)."""
    wire = _get(m, "orientations", (dict, type(None)))
    if wire is None:
        return None
    if pose is None:
        raise MessageError("field", "`orientations` need the `pose` (its root position)")
    arrays = {
        "absolute": unpack_array(wire.get("absolute"), "orientations.absolute", "<f8", (N_JOINTS, 4)),
        "hierarchical": unpack_array(wire.get("hierarchical"), "orientations.hierarchical", "<f8", (N_JOINTS, 4)),
        "bone_lengths": unpack_array(wire.get("bone_lengths"), "orientations.bone_lengths", "<f8", (N_JOINTS,)),
        "joint_offsets": unpack_array(wire.get("joint_offsets"), "orientations.joint_offsets", "<f8", (N_JOINTS, 3)),
    }
    if (
        not (arrays["bone_lengths"] <= MAX_BONE_M).all()
        or not (np.abs(arrays["joint_offsets"]) <= MAX_JOINT_OFFSET_M).all()
    ):
        raise MessageError(
            "field", f"`orientations`: bones must be 0-{MAX_BONE_M:g} m, joint offsets within {MAX_JOINT_OFFSET_M:g} m"
        )
    try:
        return Orientations(root_position=pose.root_position, **arrays)
    except ValueError as exc:
        raise MessageError("field", f"`orientations.{str(exc).lstrip('`')}") from None


# ----------------------------------------------------------------------------- people

#: What a person of a frame is to the tracker: ``tracked`` (seen, and one of those it follows),
#: ``detected`` (seen, not followed: more people than ``--max-people``), ``hidden`` (not seen in
#: this frame but kept for a moment: behind another, or stepped out of view; their id stays).
PERSON_STATES: tuple[str, ...] = ("tracked", "detected", "hidden")
#: What can happen to a person in a frame, in the order reported (``depthpose.tracker.multi.EVENTS``).
EVENT_KINDS: tuple[str, ...] = ("appeared", "tracked", "untracked", "lost")
#: A frame lists at most this many people (the Kinect SDK saw 6).
MAX_PEOPLE_LISTED = 32
#: Person ids are 1 and up; 0 in a pose message means no one.
NO_PERSON = 0


@dataclass(frozen=True, slots=True)
class PersonInView:
    """One person of a frame: their id, what the tracker does with them, where they stand."""

    id: int  # >= 1, kept while they stay in view, not reused
    state: str  # one of PERSON_STATES
    position: tuple[float, float, float]  # their centroid (hidden: where last seen), metres, camera frame


@dataclass(frozen=True, slots=True)
class PersonEvent:
    """Something that happened to a person in a frame."""

    kind: str  # one of EVENT_KINDS
    person: int


def _maps(m: dict, name: str, most: int) -> list[dict]:
    """The list of maps ``m[name]``, checked: at most ``most`` of them, each a map."""
    wire = _get(m, name, list)
    if len(wire) > most:
        raise MessageError("field", f"`{name}` holds at most {most}, got {len(wire)}")
    for k, entry in enumerate(wire):
        if not isinstance(entry, dict):
            raise MessageError("field", f"`{name}[{k}]` must be a map")
    return wire


def _people_to_wire(people: tuple[PersonInView, ...]) -> list:
    return [{"id": p.id, "state": p.state, "position": [float(x) for x in p.position]} for p in people]


def _people_from_wire(m: dict) -> tuple[PersonInView, ...]:
    people = []
    for k, entry in enumerate(_maps(m, "people", MAX_PEOPLE_LISTED)):
        position = _get(entry, "position", list)
        if len(position) != 3 or not all(
            isinstance(x, (float, int)) and not isinstance(x, bool) and math.isfinite(x) and abs(x) <= MAX_RANGE_M
            for x in position
        ):
            raise MessageError("field", f"`people[{k}].position` must be 3 finite numbers within {MAX_RANGE_M:g} m")
        people.append(
            PersonInView(
                id=_int(entry, "id", minimum=1),
                state=_str(entry, "state", PERSON_STATES),
                position=(float(position[0]), float(position[1]), float(position[2])),
            )
        )
    if len({p.id for p in people}) != len(people):
        raise MessageError("field", "`people` lists a person twice")
    return tuple(people)


def _events_to_wire(events: tuple[PersonEvent, ...]) -> list:
    return [{"kind": e.kind, "person": e.person} for e in events]


def _events_from_wire(m: dict, people: tuple[PersonInView, ...]) -> tuple[PersonEvent, ...]:
    events = []
    for entry in _maps(m, "events", 4 * MAX_PEOPLE_LISTED):
        events.append(PersonEvent(kind=_str(entry, "kind", EVENT_KINDS), person=_int(entry, "person", minimum=1)))
    listed = {p.id for p in people}
    if any(e.person not in listed for e in events if e.kind != "lost"):
        raise MessageError("field", "`events` name a person who is not in `people` (only a lost one is not)")
    return tuple(events)


# ----------------------------------------------------------------------------- messages


@dataclass(frozen=True, eq=False, kw_only=True)
class _Header:
    """The fields every per-frame message starts with (see the module docstring)."""

    camera: str
    stream: int  # id of the capture run the frame belongs to
    seq: int  # frame number within the stream, from 0, increasing
    t_capture_ns: int  # when the frame was captured, Unix time in nanoseconds

    def _header(self) -> dict:
        return {"camera": self.camera, "stream": self.stream, "seq": self.seq, "t_capture_ns": self.t_capture_ns}

    @staticmethod
    def _header_from(m: dict) -> dict:
        return {
            "camera": _str(m, "camera"),
            "stream": _int(m, "stream"),
            "seq": _int(m, "seq"),
            "t_capture_ns": _int(m, "t_capture_ns"),
        }


@dataclass(frozen=True, eq=False, kw_only=True)
class FrameMessage(_Header):
    """One depth frame from capture (``depthpose/<camera>/frame``)."""

    TYPE: ClassVar[str] = "frame"

    intrinsics: Intrinsics
    depth: np.ndarray  # (H, W) uint16 millimetres, 0 = no reading
    background_id: int = 0  # the background model this frame goes with; 0: none

    def to_wire(self) -> dict:
        return {
            **self._header(),
            "intrinsics": _intrinsics_to_wire(self.intrinsics),
            "depth": pack_array(self.depth, "<u2"),
            "background_id": self.background_id,
        }

    @classmethod
    def from_wire(cls, m: dict) -> FrameMessage:
        intrinsics = _intrinsics_from_wire(m)
        return cls(
            **cls._header_from(m),
            intrinsics=intrinsics,
            depth=unpack_array(m.get("depth"), "depth", "<u2", intrinsics.shape),
            background_id=_int(m, "background_id"),
        )


@dataclass(frozen=True, eq=False, kw_only=True)
class BackgroundMessage:
    """The background model of a camera (``depthpose/<camera>/background``, also queryable).

    Its id is its content's (:func:`background_content_id`), checked on receipt: a background
    whose depth does not give its id (damaged, or not what capture published) is rejected.
    """

    TYPE: ClassVar[str] = "background"

    camera: str
    background_id: int  # > 0, background_content_id(depth); frames name the background they go with
    intrinsics: Intrinsics
    depth: np.ndarray  # (H, W) uint16 millimetres, the empty scene

    def to_wire(self) -> dict:
        return {
            "camera": self.camera,
            "background_id": self.background_id,
            "intrinsics": _intrinsics_to_wire(self.intrinsics),
            "depth": pack_array(self.depth, "<u2"),
        }

    @classmethod
    def from_wire(cls, m: dict) -> BackgroundMessage:
        intrinsics = _intrinsics_from_wire(m)
        background_id = _int(m, "background_id", minimum=1)
        depth = unpack_array(m.get("depth"), "depth", "<u2", intrinsics.shape)
        if background_content_id(depth) != background_id:
            raise MessageError("field", f"`background_id` {background_id} is not its depth's content id")
        return cls(camera=_str(m, "camera"), background_id=background_id, intrinsics=intrinsics, depth=depth)


def background_content_id(depth: np.ndarray) -> int:
    """The id of a background frame's content: a non-zero CRC-32 of its shape and its bytes as
    little-endian uint16 (the wire's)."""
    data = np.ascontiguousarray(depth, dtype="<u2")
    return zlib.crc32(repr(data.shape).encode() + data.tobytes()) or 1


#: At most this many people are tracked at once (``depthpose.tracker.multi.MAX_PEOPLE``).
MAX_TRACKED_PEOPLE = 6


@dataclass(frozen=True, eq=False, kw_only=True)
class PersonFeatures:
    """The features of one tracked person in a frame (paper Sect. 2, 3.2).

    The cloud travels in the camera frame together with the normalising transform
    (``centroid``, ``view_angle``): the normalised cloud is that transform applied to it,
    and the fusion stage works in the camera frame.  For a camera the features stage levels
    (tilted: a camera on a shelf looking down) the cloud, the depth image, its intrinsics and
    the extrema are those of a level camera at its place, and ``to_camera`` turns them into the
    camera's frame (absent: none; the pose messages are always in the camera's frame).  The
    fields are those of the tracker's ``FrameFeatures`` (:mod:`depthpose.tracker.wire` converts).
    """

    person: int  # the id of PersonInView
    has_person: bool  # False: the person's readings held no body this frame
    intrinsics: Intrinsics
    cloud: np.ndarray  # (n, 3) float32 metres, camera frame
    depth_m: np.ndarray  # (H, W) float32 metres, the prepared depth image of this person (0: none)
    centroid: np.ndarray  # (3,) float64, the pivot of the normalisation
    view_angle: float  # smoothed viewing direction, radians (NaN: no person)
    extrema: np.ndarray  # (<=20, 3) float64 geodesic extrema, camera frame
    timings_ms: dict[str, float]  # "prep" and "extrema"
    to_camera: np.ndarray | None = None  # (3, 3) float64 rotation, level frame -> camera frame

    def to_wire(self) -> dict:
        return {
            **({} if self.to_camera is None else {"to_camera": pack_array(self.to_camera, "<f8")}),
            "person": self.person,
            "has_person": bool(self.has_person),
            "intrinsics": _intrinsics_to_wire(self.intrinsics),
            "cloud": pack_array(self.cloud, "<f4"),
            "depth_m": pack_array(self.depth_m, "<f4"),
            "centroid": pack_array(self.centroid, "<f8"),
            "view_angle": float(self.view_angle),
            "extrema": pack_array(self.extrema, "<f8"),
            "timings_ms": {k: float(v) for k, v in self.timings_ms.items()},
        }

    @classmethod
    def from_wire(cls, m: dict) -> PersonFeatures:
        intrinsics = _intrinsics_from_wire(m)
        has_person = _get(m, "has_person", bool)
        cloud = unpack_array(m.get("cloud"), "cloud", "<f4", (None, 3))
        extrema = unpack_array(m.get("extrema"), "extrema", "<f8", (None, 3))
        centroid = unpack_array(m.get("centroid"), "centroid", "<f8", (3,))
        view_angle = _float(m, "view_angle", finite=has_person)
        if len(cloud) > intrinsics.width * intrinsics.height:
            raise MessageError("array", f"`cloud` has {len(cloud)} points, more than the image's pixels")
        if len(extrema) > MAX_EXTREMA:
            raise MessageError("array", f"`extrema` holds at most {MAX_EXTREMA} points, got {len(extrema)}")
        if has_person and not (
            np.isfinite(centroid).all() and np.isfinite(extrema).all() and len(extrema) > 0 and np.isfinite(cloud).all()
        ):
            raise MessageError(
                "field", "with a person, `centroid`, `cloud` and `extrema` must be finite and `extrema` non-empty"
            )
        if has_person and max(np.abs(a).max(initial=0.0) for a in (cloud, extrema, centroid)) > MAX_RANGE_M:
            raise MessageError("field", f"`centroid`, `cloud` and `extrema` must lie within {MAX_RANGE_M:g} m")
        if has_person and not (cloud[:, 2] >= MIN_RANGE_M).all():
            raise MessageError("field", f"`cloud` points must lie {MIN_RANGE_M:g} m or more before the camera")
        depth_m = unpack_array(m.get("depth_m"), "depth_m", "<f4", intrinsics.shape)
        if not ((depth_m >= 0.0) & (depth_m <= MAX_RANGE_M)).all():
            raise MessageError("field", f"`depth_m` must hold depths of 0-{MAX_RANGE_M:g} m")
        to_camera = None
        if m.get("to_camera") is not None:
            to_camera = _rotations_from_wire(
                unpack_array(m["to_camera"], "to_camera", "<f8", (3, 3))[None], "to_camera"
            )[0]
        return cls(
            person=_int(m, "person", minimum=1),
            has_person=has_person,
            cloud=cloud,
            intrinsics=intrinsics,
            depth_m=depth_m,
            centroid=centroid,
            view_angle=view_angle,
            extrema=extrema,
            timings_ms=_float_map(m, "timings_ms"),
            to_camera=to_camera,
        )


def _each_once(ids: list[int], name: str) -> None:
    """The people a per-person list names: at most MAX_TRACKED_PEOPLE, each once."""
    if len(ids) > MAX_TRACKED_PEOPLE or len(set(ids)) != len(ids):
        raise MessageError("field", f"`{name}` names at most {MAX_TRACKED_PEOPLE} people, each once")


def _check_tracked(ids: list[int], people: tuple[PersonInView, ...], name: str) -> None:
    """The people a per-person list names: each once, at most MAX_TRACKED_PEOPLE, and tracked in ``people``."""
    _each_once(ids, name)
    tracked = {p.id for p in people if p.state == "tracked"}
    if not set(ids) <= tracked:
        raise MessageError("field", f"`{name}` names a person whom `people` does not list as tracked")


@dataclass(frozen=True, eq=False, kw_only=True)
class FeaturesMessage(_Header):
    """The features stage's output for a frame (``depthpose/<camera>/features``): the people in
    view and the features of each tracked one (:class:`PersonFeatures`)."""

    TYPE: ClassVar[str] = "features"

    tracked: tuple[PersonFeatures, ...]  # nearest first
    people: tuple[PersonInView, ...] = ()  # everyone in view (and hidden for a moment), nearest first
    events: tuple[PersonEvent, ...] = ()
    timings_ms: dict[str, float] = field(default_factory=dict)  # "segment": finding the people

    @property
    def has_person(self) -> bool:
        """Whether any tracked person's features hold a body."""
        return any(p.has_person for p in self.tracked)

    def to_wire(self) -> dict:
        return {
            **self._header(),
            "tracked": [p.to_wire() for p in self.tracked],
            "people": _people_to_wire(self.people),
            "events": _events_to_wire(self.events),
            "timings_ms": {k: float(v) for k, v in self.timings_ms.items()},
        }

    @classmethod
    def from_wire(cls, m: dict) -> FeaturesMessage:
        tracked = []
        for k, entry in enumerate(_maps(m, "tracked", MAX_TRACKED_PEOPLE)):
            try:
                tracked.append(PersonFeatures.from_wire(entry))
            except MessageError as exc:
                raise MessageError(exc.reason, f"`tracked[{k}]`: {exc.detail}") from None
        people = _people_from_wire(m)
        _check_tracked([p.person for p in tracked], people, "tracked")
        return cls(
            **cls._header_from(m),
            tracked=tuple(tracked),
            people=people,
            events=_events_from_wire(m, people),
            timings_ms=_float_map(m, "timings_ms"),
        )


@dataclass(frozen=True, slots=True)
class PersonHypothesis:
    """The database hypothesis of one tracked person."""

    person: int
    pose: JointRotations  # the chosen database pose in the camera frame, unrefined
    previous_seq: int = -1  # seq of this person's final pose the lookup followed; -1: none


@dataclass(frozen=True, eq=False, kw_only=True)
class HypothesisMessage(_Header):
    """The database hypotheses of a frame (``depthpose/<camera>/hypothesis``, paper Sect. 3.3):
    one per tracked person with a body."""

    TYPE: ClassVar[str] = "hypothesis"

    hypotheses: tuple[PersonHypothesis, ...]
    lookup_ms: float = 0.0  # all of them

    def to_wire(self) -> dict:
        return {
            **self._header(),
            "hypotheses": [
                {"person": h.person, "pose": _pose_to_wire(h.pose), "previous_seq": h.previous_seq}
                for h in self.hypotheses
            ],
            "lookup_ms": float(self.lookup_ms),
        }

    @classmethod
    def from_wire(cls, m: dict) -> HypothesisMessage:
        hypotheses = []
        for entry in _maps(m, "hypotheses", MAX_TRACKED_PEOPLE):
            hypotheses.append(
                PersonHypothesis(
                    person=_int(entry, "person", minimum=1),
                    pose=_pose_from_wire(entry, "pose"),
                    previous_seq=_int(entry, "previous_seq", minimum=-1),
                )
            )
        _each_once([h.person for h in hypotheses], "hypotheses")
        return cls(**cls._header_from(m), hypotheses=tuple(hypotheses), lookup_ms=_float(m, "lookup_ms"))


@dataclass(frozen=True, eq=False, kw_only=True)
class PoseMessage(_Header):
    """The final pose of a frame (``depthpose/<camera>/pose``): what clients consume.

    Joints in the camera frame (metres, Kinect SDK axes), in the order of
    :data:`depthpose.skeleton.JOINT_NAMES`; NaN when no person is in view.
    """

    TYPE: ClassVar[str] = "pose"

    t_pose_ns: int  # when fusion published it, Unix time in nanoseconds
    latency_ms: float  # (t_pose_ns - t_capture_ns) / 1e6
    has_person: bool
    joints: np.ndarray  # (20, 3) float64 metres
    states: tuple[str, ...]  # per joint: "tracked", "inferred" or "not_tracked"
    winner: str  # "local", "database" or "none"
    local_only: bool  # no database hypothesis took part (`note` says why)
    carried: bool  # `pose` is followed into the next frame (False: lost or no person)
    pose: JointRotations | None  # root position (3,) and rotations (20, 3, 3) of the final pose
    view_angle: float  # smoothed viewing direction, radians (NaN: no person)
    extrema: np.ndarray  # (<=20, 3) float64 geodesic extrema, camera frame
    scores: dict[str, tuple[float, float]] = field(default_factory=dict)
    timings_ms: dict[str, float] = field(default_factory=dict)
    note: str = ""
    #: (20,) the scale of each joint's bone in the person's body against the tracking model
    #: (the personalised body, see depthpose.tracker.personalise); None: not sent (1 each).
    bone_scales: np.ndarray | None = None
    #: The joints' orientations with the person's bone lengths (depthpose.orientations): their
    #: forward kinematics gives ``joints``.  None without a person, and from a version 1 sender.
    orientations: Orientations | None = None
    #: Whose pose this is: the id of one of ``people`` (tracked); NO_PERSON (0) when no one is
    #: tracked in this frame.  A frame has one pose message per tracked person.
    person: int = NO_PERSON
    #: Everyone in view in this frame (and hidden for a moment), nearest first: the same list in
    #: each pose message of the frame.
    people: tuple[PersonInView, ...] = ()
    #: What happened to people in this frame: the same list in each pose message of the frame.
    events: tuple[PersonEvent, ...] = ()

    def to_wire(self) -> dict:
        return {
            **self._header(),
            "person": self.person,
            "people": _people_to_wire(self.people),
            "events": _events_to_wire(self.events),
            **({} if self.bone_scales is None else {"bone_scales": pack_array(self.bone_scales, "<f8")}),
            "t_pose_ns": self.t_pose_ns,
            "latency_ms": float(self.latency_ms),
            "has_person": bool(self.has_person),
            "joints": pack_array(self.joints, "<f8"),
            "states": list(self.states),
            "winner": self.winner,
            "local_only": bool(self.local_only),
            "carried": bool(self.carried),
            "pose": _pose_to_wire(self.pose),
            "orientations": _orientations_to_wire(self.orientations),
            "view_angle": float(self.view_angle),
            "extrema": pack_array(self.extrema, "<f8"),
            "scores": {k: [float(a), float(b)] for k, (a, b) in self.scores.items()},
            "timings_ms": {k: float(v) for k, v in self.timings_ms.items()},
            "note": self.note,
        }

    @classmethod
    def from_wire(cls, m: dict) -> PoseMessage:
        states = _get(m, "states", list)
        if len(states) != N_JOINTS or not all(s in TRACKING_STATES for s in states):
            raise MessageError("field", f"`states` must be {N_JOINTS} of {', '.join(TRACKING_STATES)}")
        scores = _get(m, "scores", dict)
        if not all(
            isinstance(k, str)
            and isinstance(v, list)
            and len(v) == 2
            and all(isinstance(x, (float, int)) and not isinstance(x, bool) for x in v)
            for k, v in scores.items()
        ):
            raise MessageError("field", "`scores` must map hypothesis names to two numbers")
        extrema = unpack_array(m.get("extrema"), "extrema", "<f8", (None, 3))
        if len(extrema) > MAX_EXTREMA:
            raise MessageError("array", f"`extrema` holds at most {MAX_EXTREMA} points, got {len(extrema)}")
        has_person = _get(m, "has_person", bool)
        joints = unpack_array(m.get("joints"), "joints", "<f8", (N_JOINTS, 3))
        if has_person and not np.isfinite(joints).all():
            raise MessageError("field", "with a person, `joints` must be finite")
        pose = _optional_pose_from_wire(m, "pose")
        schema = m.get("schema", SCHEMA_VERSION)
        orientations = _optional_orientations(m, pose) if schema >= 2 else None
        if schema >= 3:
            person, people = _int(m, "person"), _people_from_wire(m)
            events = _events_from_wire(m, people)
            if has_person and person == NO_PERSON:
                raise MessageError("field", "a pose with a person names the person (`person` >= 1)")
            if person != NO_PERSON:
                _check_tracked([person], people, "person")
        else:  # one person, before ids
            person, people, events = (1 if has_person else NO_PERSON), (), ()
        return cls(
            **cls._header_from(m),
            t_pose_ns=_int(m, "t_pose_ns"),
            latency_ms=_float(m, "latency_ms"),
            has_person=has_person,
            joints=joints,
            states=tuple(states),
            winner=_str(m, "winner", WINNERS),
            local_only=_get(m, "local_only", bool),
            carried=_get(m, "carried", bool),
            pose=pose,
            view_angle=_float(m, "view_angle", finite=False),
            extrema=extrema,
            scores={k: (float(a), float(b)) for k, (a, b) in scores.items()},
            timings_ms=_float_map(m, "timings_ms"),
            note=_str(m, "note"),
            bone_scales=_optional_bone_scales(m),
            orientations=orientations,
            person=person,
            people=people,
            events=events,
        )

    @property
    def carried_pose(self) -> JointRotations | None:
        """The pose the tracker follows into the next frame (None: start from the database)."""
        return self.pose if self.carried else None


@dataclass(frozen=True, eq=False, kw_only=True)
class MetricsMessage:
    """A service instance's counters and timings (``depthpose/<camera>/metrics/<service>/<instance>``)."""

    TYPE: ClassVar[str] = "metrics"

    service: str
    instance: str
    camera: str
    pid: int
    uptime_s: float
    counters: dict[str, int]  # received, dropped, rejected, published, ... per input
    rejected: dict[str, int]  # per reason of REASONS
    timings_ms: dict[str, dict[str, float]]  # name -> {"n", "p50", "p99"} over a recent window
    #: Why the instance is not healthy now (e.g. capture: no frame from the camera for 2 s);
    #: empty when it is.  Optional on the wire (absent: healthy).
    problems: tuple[str, ...] = ()
    #: Not empty while the instance has produced no output since it started: what it is doing
    #: meanwhile (e.g. compiling its kernels on the first frame).  Optional on the wire.
    starting: str = ""

    def to_wire(self) -> dict:
        return {
            "service": self.service,
            "instance": self.instance,
            "camera": self.camera,
            "pid": self.pid,
            "uptime_s": float(self.uptime_s),
            "counters": dict(self.counters),
            "rejected": dict(self.rejected),
            "timings_ms": {k: {s: float(x) for s, x in v.items()} for k, v in self.timings_ms.items()},
            "problems": list(self.problems),
            "starting": self.starting,
        }

    @classmethod
    def from_wire(cls, m: dict) -> MetricsMessage:
        counts = {}
        for name in ("counters", "rejected"):
            value = _get(m, name, dict)
            if not all(isinstance(k, str) and type(v) is int for k, v in value.items()):
                raise MessageError("field", f"`{name}` must map names to whole numbers")
            counts[name] = value
        timings = _get(m, "timings_ms", dict)
        if not all(isinstance(v, dict) for v in timings.values()):
            raise MessageError("field", "`timings_ms` must map names to maps")
        problems = _get(m, "problems", list) if "problems" in m else []
        if not all(isinstance(p, str) for p in problems):
            raise MessageError("field", "`problems` must be a list of strings")
        return cls(
            service=_str(m, "service"),
            instance=_str(m, "instance"),
            camera=_str(m, "camera"),
            pid=_int(m, "pid"),
            uptime_s=_float(m, "uptime_s"),
            **counts,
            timings_ms={k: _float_map(timings, k) for k in timings},
            problems=tuple(problems),
            starting=_str(m, "starting") if "starting" in m else "",
        )


MESSAGE_TYPES: dict[str, type] = {
    cls.TYPE: cls
    for cls in (FrameMessage, BackgroundMessage, FeaturesMessage, HypothesisMessage, PoseMessage, MetricsMessage)
}


class Message(Protocol):
    """What every message type of :data:`MESSAGE_TYPES` has."""

    TYPE: ClassVar[str]

    def to_wire(self) -> dict: ...

    @classmethod
    def from_wire(cls, m: dict) -> Self: ...


M = TypeVar("M", bound=Message)


def encode(message: Message) -> bytes:
    """The msgpack bytes of a message (one of :data:`MESSAGE_TYPES`)."""
    if not isinstance(message, tuple(MESSAGE_TYPES.values())):
        raise TypeError(f"not a message: {type(message).__name__}")
    return msgpack.packb({"schema": SCHEMA_VERSION, "type": message.TYPE, **message.to_wire()}, use_bin_type=True)


def decode(payload: bytes, kind: type[M]) -> M:
    """The message of type ``kind`` in ``payload``, validated; raises :class:`MessageError`."""
    if len(payload) > MAX_MESSAGE_BYTES:
        raise MessageError("malformed", f"{len(payload)} bytes, more than the {MAX_MESSAGE_BYTES} accepted")
    try:
        m = msgpack.unpackb(payload, raw=False, strict_map_key=True, **_LIMITS)
    except Exception as exc:  # msgpack raises ValueError, ExtraData, FormatError, StackError, ...
        raise MessageError("malformed", f"not msgpack: {type(exc).__name__}: {exc}") from None
    if not isinstance(m, dict):
        raise MessageError("malformed", f"a message is a map, got {type(m).__name__}")
    if type(m.get("schema")) is not int or m["schema"] not in READABLE_SCHEMAS:
        readable = ", ".join(map(str, READABLE_SCHEMAS[:-1])) + f" and {READABLE_SCHEMAS[-1]}"
        raise MessageError("schema", f"schema version {m.get('schema')!r}, this depthpose reads {readable}")
    if m.get("type") != kind.TYPE:
        raise MessageError("type", f"expected a {kind.TYPE} message, got {m.get('type')!r}")
    oldest = OLDEST_SCHEMA.get(kind.TYPE, READABLE_SCHEMAS[0])
    if m["schema"] < oldest:
        raise MessageError(
            "schema", f"a {kind.TYPE} message of schema version {m['schema']}: this depthpose reads {oldest} and later"
        )
    return kind.from_wire(m)
