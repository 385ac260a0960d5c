"""Poses for game clients: a typed pose and a subscriber over Zenoh.

::

    from depthpose.client import PoseSubscriber

    with PoseSubscriber("cam0") as poses:        # via the router of `depthpose up`
        for pose in poses:                       # blocks for the next pose
            hand = pose.joint("HandRight")
            if hand.position is not None:
                x, y, z = hand.position          # metres, camera frame

Several people: each tracked person's pose is a pose of its own (``pose.person``, their id),
``pose.people`` lists everyone in view in that frame and ``pose.events`` what happened to them;
``PoseSubscriber("cam0", person=2)`` keeps one person's, ``on_event=`` hears each event once and
:meth:`PoseSubscriber.people` tells who is in view.

A :class:`SkeletonPose` (the 20 joints of one person in one frame: positions and tracking states) is exactly
what the gateway answers over HTTP and pushes over its WebSocket, as JSON:
``pose.to_json()`` is one WebSocket message and ``SkeletonPose.from_json(text)`` reads one, so a
client may use Zenoh (this module) or the gateway and handle the same type.  Positions are
metres in the camera frame of the Kinect SDK (+X to the camera's left, +Y up, +Z forward, away
from the camera), joints in the order of :data:`depthpose.skeleton.JOINT_NAMES`;
``docs/messages.md`` describes the msgpack message on the wire for clients in other languages.
(The tracker's own pose, root position and joint rotations, is
:class:`depthpose.tracker.localopt.Pose`.)

:class:`SkeletonPose` and :class:`Joint` are frozen standard-library dataclasses that check
their fields when built (:class:`PoseValidationError` names the field that is wrong).  They were
pydantic models before; the pydantic names of their JSON methods still work, as aliases:
``model_dump_json`` (:meth:`~SkeletonPose.to_json`), ``model_validate_json``
(:meth:`~SkeletonPose.from_json`), ``model_dump`` and ``model_validate`` (:meth:`~SkeletonPose.to_dict`,
:meth:`~SkeletonPose.from_dict`).

This module needs numpy, msgpack and zenoh only (``pip install depthpose``): it imports nothing
of the tracker, and no pydantic (a game's ``import depthpose.client`` takes a fifth of a second).

By default a subscriber is a zenoh *client* of the router on
:data:`depthpose.bus.DEFAULT_ENDPOINT`; ``mode="peer"`` with ``connect`` (or ``listen``)
endpoints joins as a peer instead, and ``session=`` reuses a session of the caller's.
"""

from __future__ import annotations

import json
import logging
import math
import numbers
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields, replace
from typing import Any, ClassVar, Literal, NoReturn, Self, cast

import numpy as np
import zenoh

from depthpose import bus
from depthpose.engines import EnginePose, orientations_of, to_engine
from depthpose.messages import (
    EVENT_KINDS,
    MAX_PEOPLE_LISTED,
    NO_PERSON,
    PERSON_STATES,
    SCHEMA_VERSION,
    WINNERS,
    MessageError,
    PoseMessage,
    decode,
)
from depthpose.orientations import Orientations
from depthpose.skeleton import JOINT_INDEX, JOINT_NAMES, TRACKING_STATES
from depthpose.smoothing import OneEuroFilter, OneEuroSettings

log = logging.getLogger(__name__)

TrackingState = Literal["not_tracked", "inferred", "tracked"]
Winner = Literal["local", "database", "none"]
PersonState = Literal["tracked", "detected", "hidden"]
EventKind = Literal["appeared", "tracked", "untracked", "lost"]
Point = tuple[float, float, float]
Quaternion = tuple[float, float, float, float]  # (w, x, y, z)
#: A quaternion of a pose may be this far from unit length (JSON keeps 17 digits; 1e-6 for hand-made ones).
_UNIT_QUATERNION_TOLERANCE = 1e-6

#: What :class:`depthpose.bus.NoRouterError` tells a program using :class:`PoseSubscriber` to change.
_CONNECT_HINT = "is the system running there? Check `connect`, or wait longer with `connect_timeout`"
#: How often a waiting :meth:`PoseSubscriber.get` checks whether the subscriber was closed (s).
_CLOSE_POLL_S = 0.2


class PoseValidationError(MessageError):
    """A :class:`SkeletonPose` or :class:`Joint` with a field that is not valid.

    A :class:`depthpose.messages.MessageError` (reason ``field``, so a ``ValueError`` too) whose
    message names the field: ``field: not a valid pose: `joints[3].state` must be one of ...``.
    """

    def __init__(self, what: str, detail: str) -> None:
        super().__init__("field", f"not a valid {what}: {detail}")


# ----------------------------------------------------------------------------- field checks
# Lenient where pydantic's default (lax) mode was: any real number for a float, an integral
# float for an int, a list for a tuple; never a bool for a number nor a number for a string.


def _fail(what: str, name: str, expected: str, value: object) -> NoReturn:
    raise PoseValidationError(what, f"`{name}` must be {expected}, got {value!r}")


def _int(what: str, name: str, value: object) -> int:
    if type(value) is int:
        return value
    if isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_)):
        return int(value)
    if isinstance(value, float) and value.is_integer():
        return int(value)
    _fail(what, name, "an integer", value)


def _float(what: str, name: str, value: object) -> float:
    if type(value) is float:
        return value
    if isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)):
        return float(value)
    _fail(what, name, "a number", value)


def _bool(what: str, name: str, value: object) -> bool:
    if value is True or value is False or isinstance(value, np.bool_):
        return bool(value)
    _fail(what, name, "true or false", value)


def _str(what: str, name: str, value: object, choices: tuple[str, ...] | None = None) -> str:
    if not isinstance(value, str):
        _fail(what, name, "a string", value)
    if choices is not None and value not in choices:
        _fail(what, name, f"one of {', '.join(choices)}", value)
    return value if type(value) is str else str(value)


def _sequence(what: str, name: str, value: object, expected: str) -> Sequence[Any]:
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (Sequence, np.ndarray)):
        _fail(what, name, expected, value)
    return cast(Sequence[Any], value)


def _quaternion(what: str, name: str, value: object) -> Quaternion:
    if isinstance(value, (tuple, list)) and len(value) == 4:  # what from_message and JSON give: fast
        w, x, y, z = value
        if type(w) is float and type(x) is float and type(y) is float and type(z) is float:
            if abs(w * w + x * x + y * y + z * z - 1.0) <= 2 * _UNIT_QUATERNION_TOLERANCE:
                return (w, x, y, z)
    wxyz = _sequence(what, name, value, "a unit quaternion [w, x, y, z]")
    if len(wxyz) != 4:
        _fail(what, name, "a unit quaternion [w, x, y, z]", value)
    q = cast(Quaternion, tuple(_float(what, f"{name}[{i}]", v) for i, v in enumerate(wxyz)))
    if not abs(math.hypot(*q) - 1.0) <= _UNIT_QUATERNION_TOLERANCE:
        _fail(what, name, "a unit quaternion [w, x, y, z]", value)
    return q


def _xyz(what: str, name: str, value: object) -> Point:
    if isinstance(value, (tuple, list)) and len(value) == 3:  # what from_message and JSON give: fast
        x, y, z = value
        if type(x) is float and type(y) is float and type(z) is float:
            return (x, y, z)
    xyz = _sequence(what, name, value, "three numbers [x, y, z]")
    if len(xyz) != 3:
        _fail(what, name, "three numbers [x, y, z]", value)
    return (_float(what, f"{name}[0]", xyz[0]), _float(what, f"{name}[1]", xyz[1]), _float(what, f"{name}[2]", xyz[2]))


# ----------------------------------------------------------------------------- JSON text
# The JSON is written here rather than by json.dumps so that it stays byte for byte what the
# gateway sent when these types were pydantic models: floats as serde_json writes them (0.00001,
# not 1e-05; 1e+16, 2.5e-7), NaN and infinities as null, strings as UTF-8 (not \u escapes).


#: json.dumps(text, ensure_ascii=False) without its overhead: the quoted, escaped string.
_json_str: Callable[[str], str] = json.encoder.encode_basestring
_JSON_BOOL = {False: "false", True: "true"}


def _json_float(x: float) -> str:
    if not math.isfinite(x):
        return "null"
    text = float.__repr__(x)
    if "e" not in text:
        return text
    mantissa, _, exponent = text.partition("e")
    e = int(exponent)
    if e == -5:  # serde_json writes 1e-5 <= |x| < 1e-4 without an exponent, Python with one
        return ("-" if mantissa[0] == "-" else "") + "0.0000" + mantissa.lstrip("-").replace(".", "")
    return f"{mantissa}e{'+' if e > 0 else '-'}{abs(e)}"


def _json_xyz(xyz: Point | None) -> str:
    return "null" if xyz is None else f"[{_json_float(xyz[0])},{_json_float(xyz[1])},{_json_float(xyz[2])}]"


def _json_numbers(values: tuple[float, ...] | None) -> str:
    return "null" if values is None else f"[{','.join(map(_json_float, values))}]"


def _json_joint(joint: Joint) -> str:
    bone_length = "null" if joint.bone_length is None else _json_float(joint.bone_length)
    return (
        f'{{"name":{_json_str(joint.name)},"position":{_json_xyz(joint.position)},"state":{_json_str(joint.state)},'
        f'"orientation":{_json_numbers(joint.orientation)},"local_orientation":{_json_numbers(joint.local_orientation)},'
        f'"bone_length":{bone_length},"offset":{_json_numbers(joint.offset)}}}'
    )


def _finite_or_none(value: object) -> object:
    """``value`` with NaN and infinities as None (for json.dumps, which would write NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    return value


def _point(xyz: list[float]) -> Point | None:
    """A finite 3-vector (of ``ndarray.tolist()``) as a tuple; None when a coordinate is NaN or infinite."""
    x, y, z = xyz
    return (x, y, z) if math.isfinite(x) and math.isfinite(y) and math.isfinite(z) else None


def _doc(description: str) -> dict[str, str]:
    """Field metadata: the description in the gateway's OpenAPI schema (pydantic reads it)."""
    return {"description": description}


# ----------------------------------------------------------------------------- the pose


class _Fields:
    """What :class:`Joint` and :class:`SkeletonPose` share: to and from a dict and JSON, and the
    names of the pydantic models they were (``model_dump`` ..., kept for scripts written then)."""

    #: The word for one of these in error messages ("not a valid pose: ...").
    _WHAT: ClassVar[str]
    #: For the gateway's OpenAPI schema (FastAPI builds it with pydantic): no other keys.
    __pydantic_config__: ClassVar[dict[str, Any]] = {"extra": "forbid"}

    def to_dict(self) -> dict[str, Any]:
        """The JSON object as a dict of plain values (lists, dicts, None)."""
        raise NotImplementedError

    def _compact_json(self) -> str:
        raise NotImplementedError

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Self:
        """The value of a mapping of its fields (parsed JSON, or :meth:`to_dict`'s); unknown
        keys are refused, and :class:`PoseValidationError` names the field that is wrong."""
        if type(data) is not dict and not isinstance(data, Mapping):
            raise PoseValidationError(cls._WHAT, f"expected a mapping of its fields, got {type(data).__name__}")
        names, required = _field_names(cls)
        unknown = [k for k in data if k not in names]
        if unknown:
            raise PoseValidationError(cls._WHAT, f"`{unknown[0]}` is not a field (fields: {', '.join(names)})")
        missing = [name for name in required if name not in data]
        if missing:
            raise PoseValidationError(cls._WHAT, f"`{missing[0]}` is missing")
        return cast(Any, cls)(**data)

    @classmethod
    def from_json(cls, text: str | bytes | bytearray) -> Self:
        """The value of its JSON text (a pose: a gateway WebSocket message or HTTP answer)."""
        try:
            data = json.loads(text)
        except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError
            raise PoseValidationError(cls._WHAT, f"not JSON: {exc}") from None
        return cls.from_dict(data)

    def to_json(self, *, indent: int | None = None) -> str:
        """The JSON text: compact (a pose: one gateway WebSocket message), NaN as null."""
        if indent is None:
            return self._compact_json()
        # Indented output is for people: json.dumps's layout (pydantic's too), Python's float repr.
        return json.dumps(_finite_or_none(self.to_dict()), indent=indent, ensure_ascii=False)

    # --- the pydantic names

    @classmethod
    def model_validate(cls, obj: object) -> Self:
        """:meth:`from_dict` (a value of this type is returned as it is)."""
        return obj if isinstance(obj, cls) else cls.from_dict(cast(Mapping[str, Any], obj))

    @classmethod
    def model_validate_json(cls, json_data: str | bytes | bytearray) -> Self:
        """:meth:`from_json`."""
        return cls.from_json(json_data)

    def model_dump(self, *, mode: Literal["python", "json"] = "python") -> dict[str, Any]:
        """:meth:`to_dict` with ``mode="json"``; by default with tuples where the fields hold
        tuples (the ``model_dump()`` of pydantic)."""
        if mode == "json":
            return self.to_dict()
        if mode != "python":
            raise ValueError(f"`mode` must be 'python' or 'json', got {mode!r}")
        return cast(dict[str, Any], _lists_as_tuples(self.to_dict()))

    def model_dump_json(self, *, indent: int | None = None) -> str:
        """:meth:`to_json`."""
        return self.to_json(indent=indent)


def _field_names(cls: type) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The fields of a dataclass and those of them without a default."""
    names = _FIELD_NAMES.get(cls)
    if names is None:
        found = fields(cast(Any, cls))
        names = _FIELD_NAMES[cls] = tuple(f.name for f in found), tuple(f.name for f in found if f.default is MISSING)
    return names


_FIELD_NAMES: dict[type, tuple[tuple[str, ...], tuple[str, ...]]] = {}


def _lists_as_tuples(value: object) -> object:
    if isinstance(value, list):
        return tuple(_lists_as_tuples(v) for v in value)
    if isinstance(value, dict):
        return {k: _lists_as_tuples(v) for k, v in value.items()}
    return value


@dataclass(frozen=True, kw_only=True)
class Joint(_Fields):
    """One joint of a :class:`SkeletonPose`."""

    _WHAT: ClassVar[str] = "joint"

    name: str = field(metadata=_doc("Kinect SDK joint name (depthpose.skeleton.JOINT_NAMES)"))
    position: Point | None = field(
        metadata=_doc(
            "metres in the camera frame (+X to the camera's left, +Y up, +Z forward); "
            "null when not estimated (no person)"
        )
    )
    state: TrackingState = field(metadata=_doc("tracked, inferred (occluded, estimated) or not_tracked"))
    # Orientations (depthpose.orientations): None without a person or from a schema 1 sender.
    orientation: Quaternion | None = field(
        default=None,
        metadata=_doc(
            "absolute orientation of the bone that ends at this joint, camera frame: unit quaternion "
            "[w, x, y, z]; the bone's +Y runs from the parent joint to this one; null when unknown"
        ),
    )
    local_orientation: Quaternion | None = field(
        default=None,
        metadata=_doc("orientation relative to the parent's bone (the root's: to the camera), [w, x, y, z]"),
    )
    bone_length: float | None = field(
        default=None, metadata=_doc("the person's bone from the parent joint to this one, metres (0 for the root)")
    )
    offset: Point | None = field(
        default=None,
        metadata=_doc("the joint's position from the bone's pivot, metres, in the bone's axes (orientation)"),
    )

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "name", _str("joint", "name", self.name))
        if self.position is not None:
            put(self, "position", _xyz("joint", "position", self.position))
        put(self, "state", _str("joint", "state", self.state, TRACKING_STATES))
        for name in ("orientation", "local_orientation"):
            if getattr(self, name) is not None:
                put(self, name, _quaternion("joint", name, getattr(self, name)))
        if self.bone_length is not None:
            put(self, "bone_length", _float("joint", "bone_length", self.bone_length))
        if self.offset is not None:
            put(self, "offset", _xyz("joint", "offset", self.offset))

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of the joint as a dict (``position`` a list or None)."""

        def listed(value: tuple[float, ...] | None) -> list[float] | None:
            return None if value is None else list(value)

        return {
            "name": self.name,
            "position": listed(self.position),
            "state": self.state,
            "orientation": listed(self.orientation),
            "local_orientation": listed(self.local_orientation),
            "bone_length": self.bone_length,
            "offset": listed(self.offset),
        }

    def _compact_json(self) -> str:
        return _json_joint(self)


@dataclass(frozen=True, kw_only=True)
class Person(_Fields):
    """One person in view in a frame (:attr:`SkeletonPose.people`)."""

    _WHAT: ClassVar[str] = "person"

    id: int = field(metadata=_doc("the person's id: kept while they stay in view, not reused"))
    state: PersonState = field(
        metadata=_doc(
            "tracked (a skeleton is estimated), detected (seen, not tracked: more people than "
            "--max-people) or hidden (not seen in this frame, kept for a moment)"
        )
    )
    position: Point = field(metadata=_doc("where they stand (their centroid; hidden: where last seen), metres"))

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "id", _int("person", "id", self.id))
        if self.id < 1:
            _fail("person", "id", "an id >= 1", self.id)
        put(self, "state", _str("person", "state", self.state, PERSON_STATES))
        put(self, "position", _xyz("person", "position", self.position))

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "state": self.state, "position": list(self.position)}

    def _compact_json(self) -> str:
        return f'{{"id":{self.id},"state":{_json_str(self.state)},"position":{_json_xyz(self.position)}}}'


@dataclass(frozen=True, kw_only=True)
class PersonEvent(_Fields):
    """Something that happened to a person in a frame (:attr:`SkeletonPose.events`)."""

    _WHAT: ClassVar[str] = "event"

    kind: EventKind = field(metadata=_doc("appeared, tracked, untracked (still seen) or lost"))
    person: int = field(metadata=_doc("the person's id"))

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", _str("event", "kind", self.kind, EVENT_KINDS))
        object.__setattr__(self, "person", _int("event", "person", self.person))

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "person": self.person}

    def _compact_json(self) -> str:
        return f'{{"kind":{_json_str(self.kind)},"person":{self.person}}}'


def _entries(what: str, cls: type[_Fields], value: object) -> tuple:
    """A tuple of ``cls`` (Person, PersonEvent) from themselves or their dicts."""
    items = _sequence("pose", what, value, f"a list of {cls._WHAT}s")
    if len(items) > 4 * MAX_PEOPLE_LISTED:
        _fail("pose", what, f"at most {4 * MAX_PEOPLE_LISTED} entries", f"{len(items)} entries")
    out = []
    for k, item in enumerate(items):
        try:
            out.append(item if isinstance(item, cls) else cls.from_dict(item))
        except PoseValidationError as exc:
            raise PoseValidationError("pose", f"`{what}[{k}]`: {exc.detail}") from None
    return tuple(out)


@dataclass(frozen=True, kw_only=True)
class SkeletonPose(_Fields):
    """The pose of one depth frame: what the gateway's JSON holds and game clients use.

    Built from the wire message by :meth:`from_message`; ``schema_version`` is the message
    schema it came from.
    """

    _WHAT: ClassVar[str] = "pose"

    schema_version: int = field(metadata=_doc("version of the message schema (docs/messages.md)"))
    camera: str
    stream: int = field(metadata=_doc("id of the capture run; a new one when capture restarts"))
    seq: int = field(metadata=_doc("frame number within the stream, from 0, increasing"))
    t_capture_ns: int = field(metadata=_doc("capture time, Unix time in nanoseconds"))
    t_pose_ns: int = field(metadata=_doc("when fusion published the pose, Unix time in nanoseconds"))
    latency_ms: float = field(metadata=_doc("capture to pose, milliseconds"))
    has_person: bool
    joints: tuple[Joint, ...] = field(metadata=_doc("20 joints in the order of JOINT_NAMES"))
    winner: Winner = field(
        metadata=_doc("the hypothesis chosen: local optimisation, database lookup, none (no person)")
    )
    local_only: bool = field(metadata=_doc("no database hypothesis took part (note says why)"))
    carried: bool = field(metadata=_doc("the pose is followed into the next frame"))
    view_angle: float | None = field(metadata=_doc("smoothed viewing direction, radians; null without a person"))
    extrema: tuple[Point, ...] = field(metadata=_doc("geodesic extrema of the body, camera frame, metres"))
    timings_ms: dict[str, float] = field(metadata=_doc("per-stage processing time of this frame, ms"))
    note: str = ""
    person: int = field(
        default=NO_PERSON,
        metadata=_doc("whose pose this is: a tracked person's id (people); 0 when no one is tracked"),
    )
    people: tuple[Person, ...] = field(
        default=(), metadata=_doc("everyone in view in this frame (and hidden for a moment), nearest first")
    )
    events: tuple[PersonEvent, ...] = field(
        default=(), metadata=_doc("what happened to people in this frame (the same in each pose of the frame)")
    )

    def __post_init__(self) -> None:
        what, put = "pose", object.__setattr__
        for name in ("schema_version", "stream", "seq", "t_capture_ns", "t_pose_ns"):
            put(self, name, _int(what, name, getattr(self, name)))
        camera = _str(what, "camera", self.camera)
        try:
            bus.check_camera_id(camera)
        except ValueError as exc:
            raise PoseValidationError(what, str(exc)) from None
        put(self, "camera", camera)
        put(self, "latency_ms", _float(what, "latency_ms", self.latency_ms))
        for name in ("has_person", "local_only", "carried"):
            put(self, name, _bool(what, name, getattr(self, name)))
        put(self, "joints", _joints(self.joints))
        put(self, "winner", _str(what, "winner", self.winner, WINNERS))
        if self.view_angle is not None:
            put(self, "view_angle", _float(what, "view_angle", self.view_angle))
        extrema = _sequence(what, "extrema", self.extrema, "a list of [x, y, z]")
        put(self, "extrema", tuple(_xyz(what, f"extrema[{i}]", p) for i, p in enumerate(extrema)))
        if not isinstance(self.timings_ms, Mapping):
            _fail(what, "timings_ms", "a mapping of names to numbers", self.timings_ms)
        items = self.timings_ms.items()
        timings = {_str(what, "timings_ms", k): _float(what, f"timings_ms[{k!r}]", v) for k, v in items}
        put(self, "timings_ms", timings)
        put(self, "note", _str(what, "note", self.note))
        put(self, "person", _int(what, "person", self.person))
        put(self, "people", _entries("people", Person, self.people))
        put(self, "events", _entries("events", PersonEvent, self.events))

    @classmethod
    def from_message(cls, message: PoseMessage) -> SkeletonPose:
        """The pose of a decoded wire message; :class:`PoseValidationError` (a
        :class:`depthpose.messages.MessageError`, reason ``field``) when it names an invalid
        camera id."""
        positions = np.asarray(message.joints, dtype=np.float64).tolist()
        if message.orientations is None:
            joints = tuple(
                Joint(name=name, position=_point(xyz), state=cast(TrackingState, state))
                for name, xyz, state in zip(JOINT_NAMES, positions, message.states)
            )
        else:
            joints = _oriented_joints(positions, message.states, message.orientations)
        view_angle = float(message.view_angle)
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
            extrema=tuple(
                p for p in map(_point, np.asarray(message.extrema, dtype=np.float64).tolist()) if p is not None
            ),
            timings_ms=dict(message.timings_ms),
            note=message.note,
            person=message.person,
            people=tuple(
                Person(id=p.id, state=cast(PersonState, p.state), position=p.position) for p in message.people
            ),
            events=tuple(PersonEvent(kind=cast(EventKind, e.kind), person=e.person) for e in message.events),
        )

    @classmethod
    def from_payload(cls, payload: bytes) -> SkeletonPose:
        """The pose in a zenoh payload (msgpack); raises :class:`depthpose.messages.MessageError`."""
        return cls.from_message(decode(payload, PoseMessage))

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of the pose as a dict of plain values (lists, dicts, None)."""
        return {
            "schema_version": self.schema_version,
            "camera": self.camera,
            "stream": self.stream,
            "seq": self.seq,
            "t_capture_ns": self.t_capture_ns,
            "t_pose_ns": self.t_pose_ns,
            "latency_ms": self.latency_ms,
            "has_person": self.has_person,
            "joints": [j.to_dict() for j in self.joints],
            "winner": self.winner,
            "local_only": self.local_only,
            "carried": self.carried,
            "view_angle": self.view_angle,
            "extrema": [list(p) for p in self.extrema],
            "timings_ms": dict(self.timings_ms),
            "note": self.note,
            "person": self.person,
            "people": [p.to_dict() for p in self.people],
            "events": [e.to_dict() for e in self.events],
        }

    def _compact_json(self) -> str:
        f, s = _json_float, _json_str
        view_angle = "null" if self.view_angle is None else f(self.view_angle)
        return (
            f'{{"schema_version":{self.schema_version},"camera":{s(self.camera)},"stream":{self.stream},'
            f'"seq":{self.seq},"t_capture_ns":{self.t_capture_ns},"t_pose_ns":{self.t_pose_ns},'
            f'"latency_ms":{f(self.latency_ms)},"has_person":{_JSON_BOOL[self.has_person]},'
            f'"joints":[{",".join(map(_json_joint, self.joints))}],"winner":{s(self.winner)},'
            f'"local_only":{_JSON_BOOL[self.local_only]},"carried":{_JSON_BOOL[self.carried]},'
            f'"view_angle":{view_angle},"extrema":[{",".join(map(_json_xyz, self.extrema))}],'
            f'"timings_ms":{{{",".join(f"{s(k)}:{f(v)}" for k, v in self.timings_ms.items())}}},'
            f'"note":{s(self.note)},"person":{self.person},'
            f'"people":[{",".join(p._compact_json() for p in self.people)}],'
            f'"events":[{",".join(e._compact_json() for e in self.events)}]}}'
        )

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

    def orientations(self) -> Orientations | None:
        """The joints' orientations, bone lengths and offsets as arrays (forward kinematics:
        :meth:`depthpose.orientations.Orientations.joints`); None when the pose has none."""
        return orientations_of(self.joints)

    def in_engine(self, engine: str) -> EnginePose | None:
        """The pose in a game engine's coordinates: ``"unity"``, ``"unreal"`` or ``"godot"``
        (:mod:`depthpose.engines`); None when the pose has no orientations (no person)."""
        return to_engine(self, engine)


def _oriented_joints(positions: list[list[float]], states: Sequence[str], o: Orientations) -> tuple[Joint, ...]:
    """The joints of a message with its orientations, bone lengths and offsets."""
    rows = zip(
        JOINT_NAMES,
        positions,
        states,
        o.absolute.tolist(),
        o.hierarchical.tolist(),
        o.bone_lengths.tolist(),
        o.joint_offsets.tolist(),
    )
    return tuple(
        Joint(
            name=name,
            position=_point(xyz),
            state=cast(TrackingState, state),
            orientation=cast(Quaternion, tuple(q)),
            local_orientation=cast(Quaternion, tuple(h)),
            bone_length=length,
            offset=cast(Point, tuple(d)),
        )
        for name, xyz, state, q, h, length, d in rows
    )


def _joints(value: object) -> tuple[Joint, ...]:
    """The 20 joints of a pose, in order: :class:`Joint` s or mappings of their fields."""
    joints = []
    for i, joint in enumerate(_sequence("pose", "joints", value, "a list of joints")):
        if not isinstance(joint, Joint):
            if not isinstance(joint, Mapping):
                _fail("pose", f"joints[{i}]", "a joint (an object of name, position and state)", joint)
            try:
                joint = Joint.from_dict(joint)
            except PoseValidationError as exc:
                detail = exc.detail.removeprefix("not a valid joint: ").replace("`", f"`joints[{i}].", 1)
                raise PoseValidationError("pose", detail) from None
        joints.append(joint)
    names = tuple(j.name for j in joints)
    if names != JOINT_NAMES:
        raise PoseValidationError(
            "pose",
            f"`joints` must be the {len(JOINT_NAMES)} joints {', '.join(JOINT_NAMES)} in order, "
            f"got {', '.join(names) or 'none'}",
        )
    return tuple(joints)


#: The (camera, person) pairs a :class:`PoseSmoother` keeps a filter for, at most (the longest unseen go first).
SMOOTHER_MAX_CAMERAS = 64


class PoseSmoother:
    """Smooths the joint positions of a stream of poses: a One Euro filter per camera and person
    (:mod:`depthpose.smoothing`; the trade-off between jitter and lag, and what the defaults
    measure, is documented there).

    Call it with each pose, in the order they come: it returns the pose with its positions
    filtered (every other field as it was). The filter runs on the capture time
    (``t_capture_ns``), so poses dropped on the way only widen a step; it starts afresh with a
    new stream (capture restarted), a pose without a person, or a gap of ``reset_after_s``.

    Parameters
    ----------
    settings : OneEuroSettings
        ``min_cutoff``, ``beta``, ``d_cutoff`` (defaults: the measured ones).
    """

    def __init__(self, settings: OneEuroSettings = OneEuroSettings()) -> None:
        self.settings = settings
        #: (camera, person) -> (stream, filter)
        self._filters: dict[tuple[str, int], tuple[int, OneEuroFilter]] = {}

    def __call__(self, pose: SkeletonPose) -> SkeletonPose:
        if pose.person == NO_PERSON:  # no one tracked: every filter of the camera starts afresh
            for gone in [k for k in self._filters if k[0] == pose.camera]:
                del self._filters[gone]
        key = (pose.camera, pose.person)
        stream, filter_ = self._filters.pop(key, (pose.stream, None))
        if filter_ is None or stream != pose.stream:
            filter_ = OneEuroFilter(self.settings)
        self._filters[key] = (pose.stream, filter_)  # the most recent last
        while len(self._filters) > SMOOTHER_MAX_CAMERAS:
            del self._filters[next(iter(self._filters))]
        if not pose.has_person:
            filter_.reset()
            return pose
        smooth = filter_(pose.positions(), pose.t_capture_ns / 1e9)
        joints = tuple(
            j if j.position is None else replace(j, position=(float(p[0]), float(p[1]), float(p[2])))
            for j, p in zip(pose.joints, smooth)
        )
        return replace(pose, joints=joints)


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
    connect_timeout : float or None
        Seconds a client waits for its router (default 3); then it raises
        :class:`depthpose.bus.NoRouterError` (a ``ConnectionError``) naming the endpoints.
        None: wait until the router answers (Ctrl-C ends the wait).
    smoothing : OneEuroSettings, True or None
        Smooth the joint positions (:class:`PoseSmoother`): ``True`` with the default
        settings; None or False (default): the raw poses.
    person : int, optional
        Only this person's poses (a person id of :attr:`SkeletonPose.people`); None (default):
        every person's.  A frame with two tracked people gives two poses, one per person.
    on_event : callable, optional
        ``on_event(camera, event)`` once per :class:`PersonEvent` (appeared, tracked, untracked,
        lost) as the poses carrying them are taken (on zenoh's thread with ``callback``, else in
        :meth:`get`): each event once, though every pose of its frame carries it.  With a queue, the
        events of poses dropped unread (the consumer fell behind) are not seen.

    Use it as a context manager, or call :meth:`close`.  :meth:`people` tells who is in view.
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
        connect_timeout: float | None = bus.DEFAULT_CONNECT_TIMEOUT_S,
        smoothing: OneEuroSettings | bool | None = None,
        person: int | None = None,
        on_event: Callable[[str, PersonEvent], None] | None = None,
    ) -> None:
        self.key = bus.pose_key(camera)
        if person is not None and (isinstance(person, bool) or not isinstance(person, int) or person < 0):
            raise ValueError(f"`person` must be a person id (an int >= 0) or None, got {person!r}")
        self.person = person
        self._on_event = on_event
        #: camera -> ((stream, seq) of the newest frame taken, its people)
        self._frames: dict[str, tuple[tuple[int, int], tuple[Person, ...]]] = {}
        if smoothing is True:
            smoothing = OneEuroSettings()
        if smoothing not in (None, False) and not isinstance(smoothing, OneEuroSettings):
            raise TypeError(f"`smoothing` must be OneEuroSettings, True or None, got {smoothing!r}")
        self._smoother = PoseSmoother(smoothing) if isinstance(smoothing, OneEuroSettings) else None
        if mode not in ("client", "peer"):
            raise ValueError(f"`mode` must be 'client' or 'peer', got {mode!r}")
        self._counters = bus.Counters()
        self._rejections_log = bus.RateLimitedLog(log)
        self._callback = callback
        self._inbox = None if callback is not None else bus.Inbox("pose", self._counters, capacity=queue_size)
        self._owns_session = session is None
        if session is None:
            settings = bus.BusSettings(
                mode=mode, connect=tuple(connect), listen=tuple(listen), connect_timeout_s=connect_timeout
            )
            session = bus.open_session(settings, hint=_CONNECT_HINT)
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
            pose = SkeletonPose.from_payload(payload)
        except MessageError as exc:
            self._counters.add("pose_rejected")
            self._counters.reject(exc.reason)
            self._rejections_log.warning("rejected a pose message on %s: %s", self.key, exc)
            return None
        self._take_frame(pose)
        if self.person is not None and pose.person != self.person:
            return None
        return pose if self._smoother is None else self._smoother(pose)

    def _take_frame(self, pose: SkeletonPose) -> None:
        """Note the people of a pose's frame, and report its events, once per frame."""
        frame = (pose.stream, pose.seq)
        known = self._frames.get(pose.camera)
        if known is not None and known[0] == frame:
            return
        self._frames.pop(pose.camera, None)
        self._frames[pose.camera] = (frame, pose.people)
        while len(self._frames) > SMOOTHER_MAX_CAMERAS:
            del self._frames[next(iter(self._frames))]
        if self._on_event is not None:
            for event in pose.events:
                try:
                    self._on_event(pose.camera, event)
                except Exception:  # a client's bug must not kill zenoh's thread
                    log.exception("the event callback raised")

    def people(self, camera: str | None = None) -> tuple[Person, ...]:
        """Everyone in view of ``camera`` (None: the camera of the newest pose) in the newest
        frame taken, nearest first: id, ``tracked`` / ``detected`` / ``hidden``, position."""
        if camera is None:
            camera = next(reversed(self._frames), None) if self._frames else None
        found = self._frames.get(camera) if camera is not None else None
        return () if found is None else found[1]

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
