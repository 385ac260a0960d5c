"""The message schema: round trips, the wire form, and every kind of rejection."""

from __future__ import annotations

import dataclasses
import math
import pickle

import msgpack
import numpy as np
import pytest

from depthpose.camera import SR4000
from depthpose.messages import (
    MAX_MESSAGE_BYTES,
    NO_PERSON,
    REASONS,
    SCHEMA_VERSION,
    BackgroundMessage,
    FeaturesMessage,
    FrameMessage,
    HypothesisMessage,
    JointRotations,
    MessageError,
    MetricsMessage,
    PersonEvent,
    PersonFeatures,
    PersonHypothesis,
    PersonInView,
    PoseMessage,
    background_content_id,
    decode,
    encode,
)
from depthpose.skeleton import N_JOINTS

HEADER = {"camera": "cam0", "stream": 7, "seq": 41, "t_capture_ns": 1_765_000_000_123_456_789}
rng = np.random.default_rng(0)


def _rotations(n: int) -> np.ndarray:
    """(n, 3, 3) random rotation matrices (QR of Gaussian matrices, signs fixed, det +1)."""
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1.0
    return q


def _pose() -> JointRotations:
    return JointRotations(rng.normal(size=3), _rotations(N_JOINTS))


def _frame() -> FrameMessage:
    return FrameMessage(
        **HEADER, intrinsics=SR4000, background_id=12, depth=rng.integers(0, 6000, SR4000.shape).astype(np.uint16)
    )


PEOPLE = (PersonInView(3, "tracked", (0.1, 0.0, 3.0)), PersonInView(1, "detected", (-1.0, 0.1, 4.0)))


def _in_frame(*tracked: PersonFeatures) -> FeaturesMessage:
    """The features message of a frame whose tracked people are ``tracked`` (of PEOPLE)."""
    return FeaturesMessage(**HEADER, tracked=tracked, people=PEOPLE, events=(PersonEvent("appeared", 3),))


def _tamper_person(person: PersonFeatures, **changes) -> bytes:
    """The features message of ``person`` with fields of the person's map replaced."""
    wire = msgpack.unpackb(encode(_in_frame(person)))
    wire["tracked"][0].update(changes)
    return msgpack.packb(wire)


def _features(has_person: bool = True) -> PersonFeatures:
    n = 500 if has_person else 3
    return PersonFeatures(
        person=3,
        has_person=has_person,
        cloud=(rng.normal(size=(n, 3)) * 0.3 + [0.0, 0.0, 3.0]).astype(np.float32),  # a body 3 m away
        depth_m=rng.random(SR4000.shape).astype(np.float32),
        intrinsics=SR4000,
        centroid=rng.normal(size=3) if has_person else np.full(3, np.nan),
        view_angle=0.3 if has_person else math.nan,
        extrema=rng.normal(size=(20 if has_person else 0, 3)),
        timings_ms={"prep": 0.7, "extrema": 1.1},
    )


def _pose_message(has_person: bool = True) -> PoseMessage:
    joints = rng.normal(size=(N_JOINTS, 3)) if has_person else np.full((N_JOINTS, 3), np.nan)
    return PoseMessage(
        **HEADER,
        t_pose_ns=HEADER["t_capture_ns"] + 15_000_000,
        latency_ms=15.0,
        has_person=has_person,
        joints=joints,
        states=("tracked",) * 19 + ("inferred",) if has_person else ("not_tracked",) * 20,
        winner="local" if has_person else "none",
        local_only=has_person,
        carried=has_person,
        pose=_pose() if has_person else None,
        view_angle=0.25 if has_person else math.nan,
        extrema=rng.normal(size=(20 if has_person else 0, 3)),
        scores={"local": (0.01, 0.02)} if has_person else {},
        timings_ms={"prep": 1.0, "total": 9.5},
        note="no database hypothesis within 25 ms",
        person=3 if has_person else NO_PERSON,
        people=(PersonInView(3, "tracked", (0.1, 0.0, 3.0)), PersonInView(1, "detected", (-1.0, 0.1, 4.0)))
        if has_person
        else (),
        events=(PersonEvent("tracked", 3), PersonEvent("lost", 2)) if has_person else (),
    )


def test_every_message_round_trips_exactly():
    original = _frame()
    got = decode(encode(original), FrameMessage)
    assert got.intrinsics == SR4000 and got.background_id == 12 and got.seq == 41 and got.camera == "cam0"
    assert got.t_capture_ns == HEADER["t_capture_ns"] and got.depth.dtype == np.uint16
    np.testing.assert_array_equal(got.depth, original.depth)

    background = BackgroundMessage(
        camera="cam0", background_id=background_content_id(original.depth), intrinsics=SR4000, depth=original.depth
    )
    np.testing.assert_array_equal(decode(encode(background), BackgroundMessage).depth, original.depth)
    # the id is the content's: a damaged depth (or a made-up id) is refused
    damaged = original.depth.copy()
    damaged[3, 4] ^= 1
    with pytest.raises(MessageError, match="not its depth's content id"):
        decode(encode(dataclasses.replace(background, depth=damaged)), BackgroundMessage)

    for has_person in (True, False):
        sent = _features(has_person)
        message = decode(encode(_in_frame(sent)), FeaturesMessage)
        assert message.people == PEOPLE and message.events == (PersonEvent("appeared", 3),)
        assert message.has_person is has_person and message.timings_ms == {}
        (f,) = message.tracked
        assert f.person == 3
        for name in ("cloud", "depth_m", "centroid", "extrema"):
            np.testing.assert_array_equal(getattr(f, name), getattr(sent, name))
            assert getattr(f, name).dtype == getattr(sent, name).dtype
        assert f.has_person is has_person and f.timings_ms == sent.timings_ms
        assert f.intrinsics == SR4000 and (f.view_angle == 0.3 or math.isnan(f.view_angle))
        assert f.to_camera is None and "to_camera" not in msgpack.unpackb(encode(_in_frame(sent)))["tracked"][0]
    levelled = dataclasses.replace(_features(), to_camera=_rotations(1)[0])
    got = decode(encode(_in_frame(levelled)), FeaturesMessage).tracked[0]
    np.testing.assert_array_equal(got.to_camera, levelled.to_camera)
    nobody = decode(encode(FeaturesMessage(**HEADER, tracked=())), FeaturesMessage)
    assert nobody.tracked == () and nobody.people == () and not nobody.has_person

    poses = (PersonHypothesis(3, _pose(), previous_seq=40), PersonHypothesis(5, _pose()))
    h = decode(encode(HypothesisMessage(**HEADER, hypotheses=poses, lookup_ms=0.8)), HypothesisMessage)
    assert [(x.person, x.previous_seq) for x in h.hypotheses] == [(3, 40), (5, -1)] and h.seq == 41
    for got, sent in zip(h.hypotheses, poses):
        np.testing.assert_array_equal(got.pose.rotations, sent.pose.rotations)

    for has_person in (True, False):
        sent = _pose_message(has_person)
        p = decode(encode(sent), PoseMessage)
        np.testing.assert_array_equal(p.joints, sent.joints)
        assert (p.states, p.winner, p.local_only, p.carried, p.note) == (
            sent.states,
            sent.winner,
            sent.local_only,
            sent.carried,
            sent.note,
        )
        assert (p.carried_pose is None) is not has_person and p.scores == sent.scores

    metrics = MetricsMessage(
        service="fusion",
        instance="cam0.h.1",
        camera="cam0",
        pid=1,
        uptime_s=2.5,
        counters={"published": 3},
        rejected={"schema": 1},
        timings_ms={"latency": {"n": 3.0, "p50": 12.0, "p99": 20.0}},
    )
    assert vars(decode(encode(metrics), MetricsMessage)) == vars(metrics)
    # `problems`: optional (absent from an older sender: none), a list of strings.
    unhealthy = dataclasses.replace(metrics, problems=("no frame from the source for 2.1 s",))
    assert decode(encode(unhealthy), MetricsMessage).problems == unhealthy.problems
    wire = msgpack.unpackb(encode(metrics))
    del wire["problems"]
    assert decode(msgpack.packb(wire), MetricsMessage).problems == ()
    with pytest.raises(MessageError, match="`problems` must be a list of strings"):
        decode(msgpack.packb({**wire, "problems": [1]}), MetricsMessage)


def test_the_wire_form_is_plain_msgpack_with_little_endian_arrays():
    message = _pose_message()
    wire = msgpack.unpackb(encode(message))
    assert wire["schema"] == SCHEMA_VERSION and wire["type"] == "pose"
    joints = wire["joints"]
    assert joints["dtype"] == "<f8" and joints["shape"] == [20, 3]
    assert joints["data"] == np.asarray(message.joints, dtype="<f8").tobytes()  # raw, C order
    assert isinstance(wire["states"], list) and isinstance(wire["states"][0], str)
    depth = msgpack.unpackb(encode(_frame()))["depth"]
    assert depth["dtype"] == "<u2" and depth["shape"] == [144, 176]
    with pytest.raises(TypeError, match="not a message"):
        encode({"schema": 1, "type": "pose"})


def _tamper(message, **changes) -> bytes:
    wire = msgpack.unpackb(encode(message))
    wire.update(changes)
    return msgpack.packb(wire)


@pytest.mark.parametrize(
    "payload, reason, words",
    [
        (b"\xc1", "malformed", "not msgpack"),
        (msgpack.packb([1, 2]), "malformed", "map"),
        (encode(_frame())[:-10], "malformed", "not msgpack"),
        (encode(_frame()) + b"\x00", "malformed", "not msgpack"),
        (pickle.dumps({"schema": 1}), "malformed", "not msgpack"),
        (msgpack.packb(msgpack.ExtType(1, b"x")), "malformed", "not msgpack"),
        (_tamper(_frame(), schema=4), "schema", "schema version 4, this depthpose reads 1, 2 and 3"),
        (_tamper(_frame(), schema="1"), "schema", "schema version"),
        (msgpack.packb({"type": "frame"}), "schema", "schema version None"),
        (_tamper(_frame(), type="pose"), "type", "expected a frame"),
        (_tamper(_frame(), seq=-1), "field", "`seq` must be >= 0"),
        (_tamper(_frame(), seq=True), "field", "`seq` must be int"),
        (_tamper(_frame(), camera=None), "field", "`camera` must be str"),
        (_tamper(_frame(), intrinsics={"fx": 1.0}), "field", "intrinsics"),
        (_tamper(_frame(), intrinsics={**SR4000.to_dict(), "fx": -1.0}), "field", "focal"),
        (_tamper(_frame(), depth=[1, 2]), "array", "`depth` must be a map"),
    ],
)
def test_bad_frames_are_rejected_with_their_reason(payload, reason, words):
    with pytest.raises(MessageError, match=words) as info:
        decode(payload, FrameMessage)
    assert info.value.reason == reason and reason in REASONS


def test_arrays_must_have_their_dtype_shape_and_byte_count():
    wire = msgpack.unpackb(encode(_frame()))
    depth = wire["depth"]
    cases = [
        ({**depth, "dtype": ">u2"}, "dtype <u2"),
        ({**depth, "dtype": "<f4"}, "dtype <u2"),
        ({**depth, "shape": [144, 175]}, "shape"),
        ({**depth, "shape": [144, 176, 1]}, "shape"),
        ({**depth, "shape": [-144, -176]}, "shape"),
        ({**depth, "data": depth["data"][:-2]}, "bytes"),
        ({**depth, "data": "text"}, "bytes"),
        ({**depth, "extra": 1}, "map"),
    ]
    for bad, words in cases:
        with pytest.raises(MessageError, match=words) as info:
            decode(msgpack.packb({**wire, "depth": bad}), FrameMessage)
        assert info.value.reason == "array"


def test_messages_that_make_no_sense_are_rejected():
    f = _features()
    nan_centroid = msgpack.unpackb(encode(_in_frame(_features(False))))["tracked"][0]["centroid"]
    with pytest.raises(MessageError, match="finite"):  # a person without a centroid
        decode(_tamper_person(f, centroid=nan_centroid), FeaturesMessage)
    # Finite but absurd coordinates or depths (a flipped exponent bit) are refused: kernels index by them.
    far = _features()
    cloud = far.cloud.copy()
    cloud[7, 1] = -3.2e37
    with pytest.raises(MessageError, match="within 100 m"):
        decode(encode(_in_frame(dataclasses.replace(far, cloud=cloud))), FeaturesMessage)
    for bad in (-0.5, np.nan, 1e30):
        depth = far.depth_m.copy()
        depth[3, 4] = bad
        with pytest.raises(MessageError, match="`depth_m` must hold depths"):
            decode(encode(_in_frame(dataclasses.replace(far, depth_m=depth))), FeaturesMessage)
    cloud = far.cloud.copy()
    cloud[9, 2] = 1e-5  # micrometres before the lens
    with pytest.raises(MessageError, match="0.05 m or more"):
        decode(encode(_in_frame(dataclasses.replace(far, cloud=cloud))), FeaturesMessage)
    for fx, cx in ((1e300, SR4000.cx), (SR4000.fx, -3.0)):
        odd = dataclasses.replace(SR4000, fx=fx, cx=cx)
        with pytest.raises(MessageError, match="no depth camera|principal point"):
            decode(encode(dataclasses.replace(_frame(), intrinsics=odd)), FrameMessage)
    too_many = np.zeros((21, 3))
    with pytest.raises(MessageError, match="at most 20"):
        decode(
            _tamper_person(f, extrema={"dtype": "<f8", "shape": [21, 3], "data": too_many.tobytes()}), FeaturesMessage
        )
    p = _pose_message()
    with pytest.raises(MessageError, match="states"):
        decode(_tamper(p, states=["tracked"] * 19), PoseMessage)
    with pytest.raises(MessageError, match="states"):
        decode(_tamper(p, states=["seen"] * 20), PoseMessage)
    with pytest.raises(MessageError, match="winner"):
        decode(_tamper(p, winner="magic"), PoseMessage)
    bad_pose = dataclasses.replace(p, pose=JointRotations(np.array([np.nan, 0, 0]), p.pose.rotations))
    with pytest.raises(MessageError, match="finite"):
        decode(encode(bad_pose), PoseMessage)
    with pytest.raises(MessageError, match="larger|more than"):
        decode(b"\x00" * (MAX_MESSAGE_BYTES + 1), PoseMessage)
    # Rotations must be rotations: not scaled, sheared or mirrored (hypotheses alike).
    for k, broken in ((3, 1.01 * p.pose.rotations[3]), (7, p.pose.rotations[7] @ np.diag([1.0, 1.0, -1.0]))):
        rotations = p.pose.rotations.copy()
        rotations[k] = broken
        with pytest.raises(MessageError, match=rf"rotations\[{k}\]` is not a rotation"):
            decode(encode(dataclasses.replace(p, pose=JointRotations(p.pose.root_position, rotations))), PoseMessage)
    pose = _pose()
    with pytest.raises(MessageError, match="is not a rotation"):
        shear = pose.rotations.copy()
        shear[0, 0, 1] += 0.01
        sheared = PersonHypothesis(3, JointRotations(pose.root_position, shear))
        decode(encode(HypothesisMessage(**HEADER, hypotheses=(sheared,))), HypothesisMessage)
    with pytest.raises(MessageError, match="each once"):
        twice = (PersonHypothesis(3, pose), PersonHypothesis(3, pose))
        decode(encode(HypothesisMessage(**HEADER, hypotheses=twice)), HypothesisMessage)
    with pytest.raises(MessageError, match=r"`to_camera\[0\]` is not a rotation"):
        decode(
            encode(_in_frame(dataclasses.replace(_features(), to_camera=np.diag([1.0, 1.0, -1.0])))), FeaturesMessage
        )
    with pytest.raises(MessageError, match="`to_camera` must be finite"):
        decode(encode(_in_frame(dataclasses.replace(_features(), to_camera=np.full((3, 3), np.nan)))), FeaturesMessage)
    with pytest.raises(MessageError, match="with a person, `joints` must be finite"):
        joints = p.joints.copy()
        joints[5, 1] = np.nan
        decode(encode(dataclasses.replace(p, joints=joints)), PoseMessage)
    decode(encode(_pose_message(False)), PoseMessage)  # no person: NaN joints are what it sends


def test_a_pose_carries_the_persons_bone_scales_when_given():
    p = dataclasses.replace(_pose_message(), bone_scales=np.linspace(0.9, 1.1, N_JOINTS))
    back = decode(encode(p), PoseMessage)
    np.testing.assert_array_equal(back.bone_scales, p.bone_scales)
    assert decode(encode(_pose_message()), PoseMessage).bone_scales is None  # optional: absent stays absent
    assert "bone_scales" not in msgpack.unpackb(encode(_pose_message()))
    negative = dataclasses.replace(p, bone_scales=-np.ones(N_JOINTS))
    with pytest.raises(MessageError, match="bone_scales"):
        decode(encode(negative), PoseMessage)
    with pytest.raises(MessageError, match="bone_scales"):
        decode(_tamper(p, bone_scales={"dtype": "<f8", "shape": [3], "data": np.ones(3).tobytes()}), PoseMessage)


# ----------------------------------------------------------------------------- orientations (schema 2)


def _oriented_pose_message() -> PoseMessage:
    """A pose message whose orientations come from the pose by forward kinematics: a stick
    figure of bone lengths 0.1-0.4 m and joint offsets of a few centimetres."""
    from depthpose.kinematics import forward_kinematics
    from depthpose.orientations import Orientations
    from depthpose.skeleton import PARENTS

    pose = _pose()
    rest = np.cumsum(rng.normal(scale=0.15, size=(N_JOINTS, 3)), axis=0)
    rest[0] = 0.0
    positions, glob = forward_kinematics(rest, pose.root_position, pose.rotations)
    lengths = np.linalg.norm(rest - rest[np.maximum(PARENTS, 0)], axis=1)
    # Bone axes at rest: any rotation whose y runs along the bone.
    frames = np.tile(np.eye(3), (N_JOINTS, 1, 1))
    for j in range(1, N_JOINTS):
        y = (rest[j] - rest[PARENTS[j]]) / lengths[j]
        x = np.cross(y, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        frames[j] = np.stack([x, y, np.cross(x, y)], axis=1)
    o = Orientations.from_global_rotations(
        pose.root_position, glob, frames, lengths, rng.normal(scale=0.03, size=(20, 3))
    )
    return dataclasses.replace(_pose_message(), pose=pose, joints=o.joints(), orientations=o)


def test_a_pose_carries_its_orientations_and_they_give_its_joints():
    sent = _oriented_pose_message()
    got = decode(encode(sent), PoseMessage)
    o = got.orientations
    for name in ("absolute", "hierarchical", "bone_lengths", "joint_offsets", "root_position"):
        np.testing.assert_array_equal(getattr(o, name), getattr(sent.orientations, name))
    np.testing.assert_allclose(np.linalg.norm(o.absolute, axis=1), 1.0, atol=1e-12)
    assert np.abs(o.joints() - got.joints).max() < 1e-3  # forward kinematics gives the joints (1e-15 m)
    wire = msgpack.unpackb(encode(sent))
    assert wire["schema"] == SCHEMA_VERSION and wire["orientations"]["absolute"]["shape"] == [20, 4]
    assert decode(encode(_pose_message(has_person=False)), PoseMessage).orientations is None


def test_a_schema_1_pose_still_decodes_without_orientations():
    """What a depthpose of schema 1 sent: no `orientations` key, `schema` 1."""
    wire = msgpack.unpackb(encode(_pose_message()))
    del wire["orientations"]
    old = decode(msgpack.packb({**wire, "schema": 1}), PoseMessage)
    assert old.orientations is None and old.has_person and old.pose is not None
    np.testing.assert_array_equal(old.joints, _tamper_free_joints(wire))
    assert old.person == 1 and old.people == () and old.events == ()  # one person, before ids
    assert decode(_tamper(_frame(), schema=1), FrameMessage).seq == 41  # the frame's layout is schema 1's
    # Schema 2 requires the key (nil without orientations).
    with pytest.raises(MessageError, match="`orientations` is missing"):
        decode(msgpack.packb(wire), PoseMessage)


def _tamper_free_joints(wire: dict) -> np.ndarray:
    j = wire["joints"]
    return np.frombuffer(j["data"], dtype=j["dtype"]).reshape(j["shape"])


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda o: {**o, "absolute": {**o["absolute"], "data": np.full((20, 4), 0.7).tobytes()}}, "absolute\\[0\\]"),
        (lambda o: {**o, "hierarchical": {**o["hierarchical"], "shape": [20, 3]}}, "orientations.hierarchical"),
        (lambda o: {**o, "bone_lengths": {**o["bone_lengths"], "data": np.full(20, 9.0).tobytes()}}, "bones must"),
        (lambda o: {**o, "joint_offsets": {**o["joint_offsets"], "data": np.full(60, np.nan).tobytes()}}, "offsets"),
        (lambda o: 5, "`orientations` must be dict/NoneType"),
    ],
)
def test_bad_orientations_are_rejected(change, words):
    wire = msgpack.unpackb(encode(_oriented_pose_message()))
    with pytest.raises(MessageError, match=words) as info:
        decode(msgpack.packb({**wire, "orientations": change(wire["orientations"])}), PoseMessage)
    assert info.value.reason in ("field", "array")
    with pytest.raises(MessageError, match="need the `pose`"):
        decode(msgpack.packb({**wire, "pose": None}), PoseMessage)


# ----------------------------------------------------------------------------- people (schema 3)


def test_a_pose_names_its_person_and_lists_the_people_of_its_frame():
    sent = _pose_message()
    got = decode(encode(sent), PoseMessage)
    assert got.person == 3 and got.people == sent.people and got.events == sent.events
    wire = msgpack.unpackb(encode(sent))
    assert wire["people"][0] == {"id": 3, "state": "tracked", "position": [0.1, 0.0, 3.0]}
    assert wire["events"] == [{"kind": "tracked", "person": 3}, {"kind": "lost", "person": 2}]
    nobody = decode(encode(_pose_message(has_person=False)), PoseMessage)
    assert nobody.person == NO_PERSON and nobody.people == ()


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"person": 0}, "names the person"),
        ({"person": 1}, "does not list as tracked"),  # person 1 is only detected
        ({"person": -2}, "`person` must be >= 0"),
        ({"people": [{"id": 3, "state": "tracked", "position": [0, 0, 3]}] * 2}, "a person twice"),
        ({"people": [{"id": 3, "state": "dancing", "position": [0, 0, 3]}]}, "`state` must be one of"),
        ({"people": [{"id": 3, "state": "tracked", "position": [0, float("nan"), 3]}]}, "3 finite numbers"),
        ({"people": [{"id": 0, "state": "tracked", "position": [0, 0, 3]}]}, "`id` must be >= 1"),
        ({"people": [{"id": k, "state": "detected", "position": [0, 0, 3]} for k in range(1, 40)]}, "at most 32"),
        ({"events": [{"kind": "tracked", "person": 9}]}, "not in `people`"),
        ({"events": [{"kind": "exploded", "person": 3}]}, "`kind` must be one of"),
    ],
)
def test_bad_people_are_rejected(changes, words):
    with pytest.raises(MessageError, match=words) as info:
        decode(_tamper(_pose_message(), **changes), PoseMessage)
    assert info.value.reason == "field"


def test_features_name_only_tracked_people_and_older_layouts_are_refused_clearly():
    with pytest.raises(MessageError, match="does not list as tracked"):
        decode(encode(dataclasses.replace(_in_frame(_features()), people=PEOPLE[1:])), FeaturesMessage)
    with pytest.raises(MessageError, match="at most 6"):
        decode(_tamper(_in_frame(), tracked=[{}] * 7), FeaturesMessage)
    for kind, message in ((FeaturesMessage, _in_frame(_features())), (HypothesisMessage, None)):
        wire = {"schema": 2, "type": kind.TYPE, **HEADER} if message is None else msgpack.unpackb(encode(message))
        with pytest.raises(MessageError, match=f"a {kind.TYPE} message of schema version 2: this depthpose reads 3"):
            decode(msgpack.packb({**wire, "schema": 2}), kind)
    lost_only = dataclasses.replace(_in_frame(), events=(PersonEvent("lost", 8),))  # a lost person is listed no more
    assert decode(encode(lost_only), FeaturesMessage).events == (PersonEvent("lost", 8),)
