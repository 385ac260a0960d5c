"""depthpose.client: the SkeletonPose type and the zenoh subscriber, through a router and as a peer."""

from __future__ import annotations

import dataclasses
import json
import math
import threading

import numpy as np
import pytest
from gateway_harness import Publishers, jitter_m, noisy_still_pose, pose_message, waving_joints
from service_harness import Network, Processes, free_port, wait_until

from depthpose import bus
from depthpose.client import Joint, Person, PersonEvent, PoseSmoother, PoseSubscriber, PoseValidationError, SkeletonPose
from depthpose.messages import MessageError, PersonInView, encode
from depthpose.messages import PersonEvent as WireEvent
from depthpose.skeleton import JOINT_NAMES

#: How long a pose may take from the publisher to the subscriber (seconds).
ARRIVAL_S = 10.0


@pytest.fixture(scope="module")
def network(tmp_path_factory):
    processes = Processes(tmp_path_factory.mktemp("client-logs"), None)
    try:
        net = Network(processes)
        yield net
        net.close()
    finally:
        processes.stop_all()


def test_pose_from_a_message_keeps_every_field_and_round_trips_json():
    message = pose_message("cam0", 4)
    pose = SkeletonPose.from_message(message)
    np.testing.assert_array_equal(pose.positions(), waving_joints(4))
    assert pose.joint("HandRight").position == tuple(waving_joints(4)[JOINT_NAMES.index("HandRight")])
    assert pose.joint("HandLeft").state == "inferred" and pose.joint("Head").state == "tracked"
    assert (pose.camera, pose.stream, pose.seq, pose.winner, pose.view_angle) == ("cam0", 7, 4, "local", 0.25)
    assert pose.timings_ms == message.timings_ms and len(pose.extrema) == 5
    assert SkeletonPose.from_json(pose.to_json()) == pose
    assert SkeletonPose.from_dict(json.loads(pose.to_json())) == pose == SkeletonPose.from_dict(pose.to_dict())
    assert json.loads(pose.to_json()) == pose.to_dict()
    assert SkeletonPose.from_payload(encode(message)) == pose
    empty = SkeletonPose.from_message(pose_message("cam0", 5, has_person=False))
    assert np.isnan(empty.positions()).all() and empty.view_angle is None
    assert '"view_angle":null' in empty.to_json() and "NaN" not in empty.to_json()
    with pytest.raises(KeyError, match="no joint 'Hand'"):
        pose.joint("Hand")
    with pytest.raises(dataclasses.FrozenInstanceError):
        pose.seq = 5  # type: ignore[misc]


def test_the_pydantic_names_of_the_pose_still_work():
    """SkeletonPose was a pydantic model: scripts written then call model_dump_json & co."""
    pose = SkeletonPose.from_message(pose_message("cam0", 4))
    assert pose.model_dump_json() == pose.to_json()
    assert SkeletonPose.model_validate_json(pose.model_dump_json()) == pose
    assert SkeletonPose.model_validate(pose.model_dump()) == pose and SkeletonPose.model_validate(pose) is pose
    dumped = pose.model_dump()  # tuples where the fields hold tuples, as pydantic's model_dump()
    assert type(dumped["joints"]) is tuple and dumped["joints"][0] == pose.joints[0].model_dump()
    assert dumped["extrema"] == pose.extrema and pose.model_dump(mode="json") == pose.to_dict()
    assert json.loads(pose.model_dump_json(indent=2)) == pose.to_dict()
    assert Joint.model_validate_json(pose.joints[3].to_json()) == pose.joints[3]


def test_the_json_is_what_pydantic_wrote_byte_for_byte():
    """The gateway's JSON is the same text as when SkeletonPose was a pydantic model: checked
    against pydantic's own serialiser of the type (floats as serde_json writes them, NaN as null,
    strings as UTF-8), and the type's JSON schema is the one the gateway's OpenAPI document shows."""
    from pydantic import TypeAdapter

    adapter = TypeAdapter(SkeletonPose)
    rng = np.random.default_rng(11)
    for seq in range(40):
        message = pose_message("cam0", seq, has_person=seq % 7 != 3)
        scale = 10.0 ** rng.integers(-9, 18, size=(20, 3))  # 1e-5 ... 1e-4 and 1e16 ... included
        joints = np.where(rng.random((20, 3)) < 0.1, np.nan, message.joints * scale)
        timings = {**message.timings_ms, "tiny": 2.5e-7, "small": 3.25e-5, "huge": 1e16}
        if seq % 5 == 0:
            timings["nan"] = math.nan  # null in the JSON (which neither type reads back as a number)
        message = dataclasses.replace(message, joints=joints, timings_ms=timings, note='ünïcode "quoted"\n\x01')
        pose = SkeletonPose.from_message(message)
        assert pose.to_json() == adapter.dump_json(pose).decode()
        if seq % 5:
            assert adapter.validate_json(pose.to_json()) == pose == SkeletonPose.from_json(pose.to_json())
    schema = adapter.json_schema()
    assert schema["additionalProperties"] is False and schema["title"] == "SkeletonPose"
    optional = {"note", "person", "people", "events"}  # (schema 3's three: absent from an older gateway's JSON)
    assert set(schema["required"]) == {f.name for f in dataclasses.fields(SkeletonPose)} - optional
    joint = schema["$defs"]["Joint"]
    assert joint["additionalProperties"] is False and joint["properties"]["state"]["enum"] == [
        "not_tracked",
        "inferred",
        "tracked",
    ]
    assert "null when not estimated" in joint["properties"]["position"]["description"]
    assert schema["properties"]["winner"]["enum"] == ["local", "database", "none"]


def test_pose_rejects_joints_that_are_not_the_twenty_in_order():
    fields = SkeletonPose.from_message(pose_message("cam0", 0)).to_dict()
    with pytest.raises(PoseValidationError, match="`joints` must be the 20 joints"):
        SkeletonPose.from_dict({**fields, "joints": fields["joints"][::-1]})
    with pytest.raises(PoseValidationError, match="`joints` must be the 20 joints.*got HipCenter"):
        SkeletonPose.from_dict({**fields, "joints": fields["joints"][:19]})
    with pytest.raises(PoseValidationError, match="not a valid joint: `state` must be one of not_tracked, inferred"):
        Joint(name="Head", position=(0.0, 1.0, 2.0), state="lost")  # type: ignore[arg-type]
    with pytest.raises(MessageError, match="field: not a valid pose.*`camera`"):
        SkeletonPose.from_message(pose_message("a.b", 0))  # not a camera id (msgpack allows it)


@pytest.mark.parametrize(
    ("change", "error"),
    [
        ({"seq": "3"}, "`seq` must be an integer, got '3'"),
        ({"seq": True}, "`seq` must be an integer"),
        ({"latency_ms": None}, "`latency_ms` must be a number"),
        ({"has_person": 1}, "`has_person` must be true or false"),
        ({"winner": "best"}, "`winner` must be one of local, database, none"),
        ({"view_angle": "up"}, "`view_angle` must be a number"),
        ({"extrema": [[1.0, 2.0]]}, r"`extrema\[0\]` must be three numbers"),
        ({"timings_ms": {"prep": "fast"}}, r"`timings_ms\['prep'\]` must be a number"),
        ({"note": 5}, "`note` must be a string"),
        ({"bogus": 1}, "`bogus` is not a field"),
        ({"camera": "a/b"}, "`camera` must be 1-64 letters"),
    ],
)
def test_a_bad_field_is_named(change, error):
    fields = SkeletonPose.from_message(pose_message("cam0", 0)).to_dict()
    with pytest.raises(PoseValidationError, match=error) as caught:
        SkeletonPose.from_dict({**fields, **change})
    assert isinstance(caught.value, MessageError) and isinstance(caught.value, ValueError)
    assert caught.value.reason == "field"


def test_a_bad_joint_field_is_named_with_its_index():
    fields = SkeletonPose.from_message(pose_message("cam0", 0)).to_dict()
    joints = [dict(j) for j in fields["joints"]]
    joints[3]["position"] = [0.0, "up", 1.0]
    with pytest.raises(PoseValidationError, match=r"`joints\[3\].position\[1\]` must be a number"):
        SkeletonPose.from_dict({**fields, "joints": joints})
    joints[3] = {"name": "Head", "position": None}
    with pytest.raises(PoseValidationError, match=r"`joints\[3\].state` is missing"):
        SkeletonPose.from_dict({**fields, "joints": joints})
    del fields["seq"]
    with pytest.raises(PoseValidationError, match="`seq` is missing"):
        SkeletonPose.from_dict(fields)
    with pytest.raises(PoseValidationError, match="not JSON"):
        SkeletonPose.from_json("{not json")
    with pytest.raises(PoseValidationError, match="expected a mapping"):
        SkeletonPose.from_json("[1, 2]")


def test_construction_takes_what_pydantic_took_and_normalises_it():
    """Keyword construction, lists for tuples, ints for floats and numpy scalars, as before."""
    pose = SkeletonPose.from_message(pose_message("cam0", 2))
    fields = {f.name: getattr(pose, f.name) for f in dataclasses.fields(SkeletonPose)}
    fields.update(
        joints=list(pose.joints),
        extrema=[list(p) for p in pose.extrema],
        latency_ms=12,
        seq=np.int64(2),
        view_angle=np.float32(0.25),
    )
    again = SkeletonPose(**fields)
    assert type(again.joints) is tuple and type(again.extrema[0]) is tuple and type(again.latency_ms) is float
    assert type(again.seq) is int and again.view_angle == 0.25 and again.extrema == pose.extrema
    assert Joint(name="Head", position=[0, 1, 2], state="tracked").position == (0.0, 1.0, 2.0)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        SkeletonPose(1, "cam0")  # type: ignore[misc]  # keywords only, as pydantic's


def test_subscriber_iterates_the_poses_of_its_camera_in_order_and_counts_bad_ones(network):
    publishers = Publishers(network.session)
    try:
        with PoseSubscriber("it", connect=(network.endpoint,), queue_size=64) as poses:
            publishers.wait_matched(bus.pose_key("it"))
            for seq in range(10):
                publishers.pose(pose_message("other", seq))  # another camera: not received
                publishers.pose(pose_message("it", seq))
            publishers.put(bus.pose_key("it"), b"\xc1")
            publishers.pose(pose_message("it", 10))
            got = []
            for pose in poses:
                got.append(pose)
                if pose.seq == 10:
                    break
            assert [p.seq for p in got] == list(range(11)) and {p.camera for p in got} == {"it"}
            assert got[3] == SkeletonPose.from_message(pose_message("it", 3))
            assert poses.stats == {"received": 12, "dropped": 0, "rejected": 1}
            assert poses.get(timeout=0.05) is None
    finally:
        publishers.close()


def test_a_slow_consumer_gets_the_newest_poses(network):
    publishers = Publishers(network.session)
    try:
        with PoseSubscriber("slow", connect=(network.endpoint,), queue_size=2) as poses:
            publishers.wait_matched(bus.pose_key("slow"))
            for seq in range(6):
                publishers.pose(pose_message("slow", seq))
            publishers.pose(pose_message("slow", 99))
            wait_until(lambda: poses.stats["received"] == 7, ARRIVAL_S, "the seven poses")
            got = [poses.get(timeout=ARRIVAL_S), poses.get(timeout=ARRIVAL_S), poses.get(timeout=0.05)]
            assert [p.seq for p in got[:2]] == [5, 99] and got[2] is None
            assert poses.stats == {"received": 7, "dropped": 5, "rejected": 0}
    finally:
        publishers.close()


def test_a_subscriber_with_smoothing_filters_the_joints_of_a_still_person_and_keeps_the_rest(network):
    publishers = Publishers(network.session)
    n = 90
    try:
        with (
            PoseSubscriber("smooth", connect=(network.endpoint,), queue_size=n) as raw,
            PoseSubscriber("smooth", connect=(network.endpoint,), queue_size=n, smoothing=True) as smooth,
        ):
            publishers.wait_matched(bus.pose_key("smooth"))
            for seq in range(n):  # 30 poses a second of capture time (t_capture_ns)
                publishers.pose(noisy_still_pose("smooth", seq))
            got_raw = [raw.get(timeout=ARRIVAL_S) for _ in range(n)]
            got_smooth = [smooth.get(timeout=ARRIVAL_S) for _ in range(n)]
    finally:
        publishers.close()
    assert [p.seq for p in got_raw] == [p.seq for p in got_smooth] == list(range(n))
    positions_raw = np.stack([p.positions() for p in got_raw])
    positions_smooth = np.stack([p.positions() for p in got_smooth])
    ratio = jitter_m(positions_raw[15:]) / jitter_m(positions_smooth[15:])
    assert ratio >= 3.0, ratio
    np.testing.assert_array_equal(positions_smooth[0], positions_raw[0])  # the first pose as it came
    for a, b in zip(got_raw, got_smooth):  # only the positions change
        assert dataclasses.replace(b, joints=a.joints) == a
        assert [j.state for j in a.joints] == [j.state for j in b.joints]


def test_the_smoother_starts_afresh_with_a_new_stream_or_without_a_person():
    smoother = PoseSmoother()
    first = smoother(SkeletonPose.from_message(noisy_still_pose("cam0", 0)))
    second = smoother(SkeletonPose.from_message(noisy_still_pose("cam0", 1)))
    raw_second = SkeletonPose.from_message(noisy_still_pose("cam0", 1))
    assert first == SkeletonPose.from_message(noisy_still_pose("cam0", 0)) and second != raw_second
    restarted = SkeletonPose.from_message(noisy_still_pose("cam0", 2, stream=8))  # capture restarted
    assert smoother(restarted) == restarted
    nobody = SkeletonPose.from_message(pose_message("cam0", 3, stream=8, has_person=False))
    assert smoother(nobody) == nobody
    back = SkeletonPose.from_message(noisy_still_pose("cam0", 4, stream=8))
    assert smoother(back) == back
    with pytest.raises(TypeError, match="`smoothing`"):
        PoseSubscriber("x", session=object(), smoothing="yes")  # type: ignore[arg-type]


def test_callbacks_on_a_shared_session_and_close_ends_iteration(network):
    arrived = threading.Event()
    got = []

    def on_pose(pose):
        got.append(pose)
        if len(got) == 3:
            arrived.set()

    publishers = Publishers(network.session)
    subscriber = PoseSubscriber("*", session=network.session, callback=on_pose)
    try:
        for camera in ("cb1", "cb2", "cb1"):
            publishers.pose(pose_message(camera, 0))
        assert arrived.wait(ARRIVAL_S)
        assert sorted(p.camera for p in got) == ["cb1", "cb1", "cb2"]
        with pytest.raises(RuntimeError, match="callback"):
            subscriber.get(timeout=0)
    finally:
        subscriber.close()
        publishers.close()
    assert not network.session.is_closed()  # not ours to close

    with PoseSubscriber("done", connect=(network.endpoint,)) as poses:
        threading.Timer(0.3, poses.close).start()
        assert list(poses) == []  # iteration ends when closed


def test_peer_mode_without_a_router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        PoseSubscriber("peer", mode="peer", connect=(), listen=(endpoint,), queue_size=16) as poses,
        bus.open_session(bus.BusSettings(mode="peer", connect=(endpoint,))) as publisher_session,
    ):
        publishers = Publishers(publisher_session)
        try:
            pose = None
            for seq in range(200):  # until the peers have met (no sleeps: bounded tries)
                publishers.pose(pose_message("peer", seq))
                pose = poses.get(timeout=0.05)
                if pose is not None:
                    break
            assert pose is not None and pose.camera == "peer"
        finally:
            publishers.close()


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="`camera`"):
        PoseSubscriber("a/b")
    with pytest.raises(ValueError, match="`mode`"):
        PoseSubscriber("cam0", mode="router")


def test_the_example_game_client_prints_and_draws_the_live_skeleton(network):
    import subprocess
    import sys
    from pathlib import Path

    example = Path(__file__).resolve().parents[2] / "examples" / "print_skeleton.py"
    process = subprocess.Popen(
        [sys.executable, str(example), "--connect", network.endpoint, "--camera-id", "ex", "--count", "2", "--draw"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
    )
    publishers = Publishers(network.session)
    try:
        seq = 0
        while process.poll() is None and seq < 400:  # until it has its two poses (about 40 s at most)
            publishers.pose(pose_message("ex", seq))
            seq += 1
            try:
                process.wait(timeout=0.1)
            except subprocess.TimeoutExpired:
                pass
        output = process.communicate(timeout=ARRIVAL_S)[0]
    finally:
        publishers.close()
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, output
    lines = [line for line in output.splitlines() if line.startswith("ex #")]
    assert len(lines) == 2 and "HandLeft (+" not in lines[0] and "HandLeft (-0.23, -0.13, 2.50)?" in lines[0]
    drawing = "\n".join(line for line in output.splitlines() if not line.startswith("ex #"))
    assert drawing.count("o") >= 15 and set(drawing) <= set("o. \n")  # the joints (a few share a cell)


def test_a_pose_with_orientations_carries_them_per_joint_in_its_json():
    """Schema 2: every joint's absolute and hierarchical orientation, bone length and offset;
    the client rebuilds the arrays, their forward kinematics gives the positions, the JSON is
    still pydantic's byte for byte, and the pose converts to an engine's coordinates."""
    from pydantic import TypeAdapter
    from test_messages import _oriented_pose_message

    from depthpose.engines import convert_points

    message = dataclasses.replace(_oriented_pose_message(), camera="cam0")
    pose = SkeletonPose.from_message(message)
    head = pose.joint("Head")
    assert head.orientation == tuple(message.orientations.absolute[3])
    assert head.local_orientation == tuple(message.orientations.hierarchical[3])
    assert head.bone_length == message.orientations.bone_lengths[3] and len(head.offset) == 3
    assert SkeletonPose.from_json(pose.to_json()) == pose
    assert pose.to_json() == TypeAdapter(SkeletonPose).dump_json(pose).decode()
    o = pose.orientations()
    np.testing.assert_allclose(o.root_position, message.pose.root_position, atol=1e-12)
    np.testing.assert_allclose(o.joints(), pose.positions(), atol=1e-9)
    unreal = pose.in_engine("unreal")
    np.testing.assert_allclose(unreal.positions, convert_points(pose.positions(), "unreal"), atol=1e-9)
    # Without a person, or from a schema 1 sender: null orientations, no engine pose.
    empty = SkeletonPose.from_message(pose_message("cam0", 5, has_person=False))
    assert empty.joints[0].orientation is None and '"orientation":null' in empty.to_json()
    assert empty.orientations() is None and empty.in_engine("unity") is None
    with pytest.raises(PoseValidationError, match=r"`orientation` must be a unit quaternion"):
        Joint(name="Head", position=(0.0, 1.0, 2.0), state="tracked", orientation=(1.0, 1.0, 0.0, 0.0))


def test_two_people_one_subscriber_each_and_the_events_once_per_frame(network):
    """Over real zenoh: a frame of two tracked people is two poses; ``person=`` keeps one; the
    people of the newest frame are known and each event is reported once, though both poses of
    its frame carry it."""
    people = (PersonInView(3, "tracked", (0.0, 0.0, 3.0)), PersonInView(8, "tracked", (0.8, 0.0, 3.2)))
    events = (WireEvent("appeared", 3), WireEvent("appeared", 8), WireEvent("tracked", 3), WireEvent("tracked", 8))
    publishers = Publishers(network.session)
    heard: list[tuple[str, PersonEvent]] = []
    try:
        with (
            PoseSubscriber(
                "duo", connect=(network.endpoint,), queue_size=64, on_event=lambda c, e: heard.append((c, e))
            ) as every,
            PoseSubscriber("duo", connect=(network.endpoint,), queue_size=64, person=8) as second,
        ):
            publishers.wait_matched(bus.pose_key("duo"))
            for seq in range(3):
                for person, offset in ((3, 0.0), (8, 0.8)):
                    message = pose_message("duo", seq, person=person, people=people, offset_m=offset)
                    publishers.pose(dataclasses.replace(message, events=events if seq == 0 else ()))
            got = [every.get(timeout=ARRIVAL_S) for _ in range(6)]
            assert [(p.seq, p.person) for p in got] == [(0, 3), (0, 8), (1, 3), (1, 8), (2, 3), (2, 8)]
            assert [(p.seq, p.person) for p in (second.get(timeout=ARRIVAL_S) for _ in range(3))] == [
                (0, 8),
                (1, 8),
                (2, 8),
            ]
            assert heard == [("duo", PersonEvent(kind=k, person=p)) for k, p in ((e.kind, e.person) for e in events)]
            assert every.people("duo") == (
                Person(id=3, state="tracked", position=(0.0, 0.0, 3.0)),
                Person(id=8, state="tracked", position=(0.8, 0.0, 3.2)),
            )
            assert every.people() == every.people("duo") and every.people("nobody") == ()
            assert got[1].joint("HandRight").position[0] == pytest.approx(got[0].joint("HandRight").position[0] + 0.8)
    finally:
        publishers.close()
    with pytest.raises(ValueError, match="`person` must be a person id"):
        PoseSubscriber("x", session=object(), person=-1)  # type: ignore[arg-type]
