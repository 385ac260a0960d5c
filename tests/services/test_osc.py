"""The OSC bridge: the OSC 1.0 encoding (python-osc's), the OSCeleton mapping, and ``depthpose
osc`` as a process sending to a real UDP socket and to a real python-osc OSC server on
127.0.0.1."""

from __future__ import annotations

import dataclasses
import socket
import threading
import time

import numpy as np
import pytest
from gateway_harness import Publishers, jitter_m, noisy_still_pose, pose_message, waving_joints
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_message import OscMessage
from pythonosc.osc_packet import OscPacket
from pythonosc.osc_server import ThreadingOSCUDPServer
from service_harness import Network, Processes, free_port, wait_until

from depthpose.client import SkeletonPose
from depthpose.messages import PersonEvent, PersonInView
from depthpose.osc import OSCELETON_NAMES, OscBridge, OscSettings, encode_bundle, encode_message, osc_coordinates
from depthpose.skeleton import JOINT_NAMES

#: How long a test waits for a datagram (seconds).
RECEIVE_S = 10.0


def messages(datagram: bytes) -> list[tuple[str, list]]:
    """(address, arguments) of every message in a datagram, read by python-osc."""
    found = []
    for timed in OscPacket(datagram).messages:
        found.append((timed.message.address, list(timed.message.params)))
    return found


def test_encoding_matches_the_osc_1_0_specification_examples():
    # The spec's example message: "/oscillator/4/frequency" ,f 440.0.
    assert encode_message("/oscillator/4/frequency", 440.0) == (b"/oscillator/4/frequency\0,f\0\0\x43\xdc\x00\x00")
    # And "/foo" ,iisff 1000 -1 "hello" 1.234 5.678.
    assert encode_message("/foo", 1000, -1, "hello", 1.234, 5.678) == bytes.fromhex(
        "2f666f6f000000002c69697366660000000003e8ffffffff68656c6c6f0000003f9df3b640b5b22d"
    )
    bundle = encode_bundle([encode_message("/a", 1), encode_message("/b", "x")])
    parsed = OscBundle(bundle)
    assert parsed.num_contents == 2 and [m.address for m in parsed] == ["/a", "/b"]
    with pytest.raises(ValueError, match="`address`"):
        encode_message("joint")
    with pytest.raises(TypeError):
        encode_message("/x", True)


def test_osceleton_names_cover_the_twenty_joints_once():
    assert tuple(OSCELETON_NAMES) == JOINT_NAMES and len(set(OSCELETON_NAMES.values())) == 20
    assert OSCELETON_NAMES["HandLeft"] == "l_hand" and OSCELETON_NAMES["Spine"] == "torso"


def test_coordinates_follow_osceleton_and_the_depth_image():
    # OSCeleton: x = (1280 - X mm) / 2560, y = (1280 - Y mm) / 2560, z = Z mm * 7.8125 / 10000.
    assert osc_coordinates((0.0, 0.0, 2.0)) == pytest.approx((0.5, 0.5, 1.5625))
    left_of_camera, up, _ = osc_coordinates((0.64, 0.64, 1.0))
    assert left_of_camera == pytest.approx(0.25) and up == pytest.approx(0.25)  # image left and top
    assert osc_coordinates((0.1, -0.2, 3.0), "raw") == (0.1, -0.2, 3.0)
    with pytest.raises(ValueError, match="`coordinates`"):
        OscSettings(coordinates="metres")


def test_bridge_events_and_joints_per_pose():
    bridge = OscBridge(("127.0.0.1", 9), settings=OscSettings(bundle=False))
    with bridge:
        first = [messages(p)[0] for p in bridge.packets(SkeletonPose.from_message(pose_message("a", 0)), now=0.0)]
        assert first[:2] == [("/new_user", [1]), ("/new_skel", [1])]
        joints = first[2:]
        assert len(joints) == 20 and {a for a, _ in joints} == {"/joint"}  # tracked and inferred
        by_name = {args[0]: args[1:] for _, args in joints}
        assert by_name["r_hand"][0] == 1
        np.testing.assert_allclose(by_name["r_hand"][1:], osc_coordinates(waving_joints(0)[11]), rtol=1e-6)
        second = [messages(p)[0] for p in bridge.packets(SkeletonPose.from_message(pose_message("b", 0)), now=0.1)]
        assert second[:2] == [("/new_user", [2]), ("/new_skel", [2])]  # camera b is user 2
        again = bridge.packets(SkeletonPose.from_message(pose_message("a", 1)), now=0.2)
        assert len(again) == 20  # no new event
        gone = bridge.packets(SkeletonPose.from_message(pose_message("a", 2, has_person=False)), now=0.3)
        assert [messages(p)[0] for p in gone] == [("/lost_user", [1])]
        assert bridge.user("b") == 2


@pytest.fixture(scope="module")
def network(tmp_path_factory):
    processes = Processes(tmp_path_factory.mktemp("osc-logs"), None)
    try:
        net = Network(processes)
        net.processes = processes
        yield net
        net.close()
    finally:
        processes.stop_all()


def test_depthpose_osc_sends_to_a_udp_receiver(network):
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(RECEIVE_S)
    port = receiver.getsockname()[1]
    publishers = Publishers(network.session)
    process = network.processes.start(
        "osc",
        "osc",
        "--target",
        f"127.0.0.1:{port}",
        "--camera-id",
        "osc",
        "--connect",
        network.endpoint,
        "--lost-after",
        "0.5",
    )
    try:
        # The bridge subscribes once its session is open: publish until its first packet comes.
        got: list[tuple[str, list]] = []
        seq = 0

        def first_packet():
            nonlocal seq
            publishers.pose(pose_message("osc", seq))
            seq += 1
            receiver.settimeout(0.2)
            try:
                got.extend(messages(receiver.recvfrom(65536)[0]))
            except TimeoutError:
                return False
            return True

        wait_until(first_packet, RECEIVE_S, "the bridge's first datagram", poll_s=0.0)
        receiver.settimeout(RECEIVE_S)
        assert got == [("/new_user", [1])]
        assert messages(receiver.recvfrom(65536)[0]) == [("/new_skel", [1])]
        bundle = OscPacket(receiver.recvfrom(65536)[0])
        joints = [t.message for t in bundle.messages]
        assert len(joints) == 20 and all(isinstance(m, OscMessage) and m.address == "/joint" for m in joints)
        names = [m.params[0] for m in joints]
        assert names == [OSCELETON_NAMES[n] for n in JOINT_NAMES] and {m.params[1] for m in joints} == {1}
        head = next(m for m in joints if m.params[0] == "head")  # the head does not move
        assert head.params[2:] == pytest.approx(osc_coordinates(waving_joints(0)[3]), rel=1e-6)
        # The person leaves: /lost_user, and nothing more while no one is in view.
        publishers.pose(pose_message("osc", 1000, has_person=False))
        while (found := messages(receiver.recvfrom(65536)[0]))[0][0] == "/joint":
            pass  # bundles of poses published before
        assert found == [("/lost_user", [1])]
        # A person again, then the poses stop: /new_user, then /lost_user after --lost-after.
        publishers.pose(pose_message("osc", 1001))
        assert messages(receiver.recvfrom(65536)[0]) == [("/new_user", [1])]
        addresses = []
        while not addresses or addresses[-1] != "/lost_user":
            addresses.append(messages(receiver.recvfrom(65536)[0])[0][0])
        assert addresses == ["/new_skel", "/joint", "/lost_user"]
        assert network.processes.stop("osc") == 0
    finally:
        receiver.close()
        publishers.close()
        if process.poll() is None:
            network.processes.stop("osc")


def test_depthpose_osc_rejects_a_bad_target(capsys):
    from depthpose.cli import main

    for target in ("nohost", "127.0.0.1:0", "127.0.0.1:99999", ":7110"):
        assert main(["osc", "--target", target, "--connect", f"tcp/127.0.0.1:{free_port()}"]) == 1
        assert "`target` must be HOST:PORT" in capsys.readouterr().err, target


#: The pose rate of the rate test (poses per second) and how many poses it sends.
POSE_RATE = 30.0
PACED_POSES = 60


def test_a_python_osc_server_receives_every_joint_of_every_pose_at_the_pose_rate(network):
    received: dict[str, list[tuple[float, tuple]]] = {}
    lock = threading.Lock()

    def on_message(address: str, *args: object) -> None:
        with lock:
            received.setdefault(address, []).append((time.monotonic(), args))

    dispatcher = Dispatcher()
    dispatcher.set_default_handler(on_message)
    server = ThreadingOSCUDPServer(("127.0.0.1", 0), dispatcher)
    serving = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    serving.start()
    publishers = Publishers(network.session)
    port = server.server_address[1]
    network.processes.start(
        "osc-rate", "osc", "--target", f"127.0.0.1:{port}", "--camera-id", "oscrate", "--connect", network.endpoint
    )
    try:
        seq = 0

        def bridged() -> bool:
            nonlocal seq
            publishers.pose(pose_message("oscrate", seq))
            seq += 1
            time.sleep(0.05)  # pacing the publisher, not waiting for the bridge
            with lock:
                return bool(received.get("/joint"))

        wait_until(bridged, RECEIVE_S, "the bridge's first /joint", poll_s=0.0)
        time.sleep(0.5)  # let the poses of the warm-up through before counting
        with lock:
            assert received["/new_user"][0][1] == (1,) and received["/new_skel"][0][1] == (1,)
            received.clear()
        start = time.monotonic()
        for k in range(PACED_POSES):  # at the pose rate, on a deadline (no drift)
            time.sleep(max(0.0, start + k / POSE_RATE - time.monotonic()))
            publishers.pose(pose_message("oscrate", 100 + k))

        def all_heads() -> bool:
            with lock:
                return sum(args[0] == "head" for _, args in received.get("/joint", [])) >= PACED_POSES

        wait_until(all_heads, RECEIVE_S, f"{PACED_POSES} poses' /joint head")
        time.sleep(0.2)
        with lock:
            joints = list(received["/joint"])
            assert set(received) == {"/joint"}  # no user came or went
        per_name: dict[str, list[float]] = {}
        for t, args in joints:
            assert len(args) == 5 and args[1] == 1 and all(isinstance(v, float) for v in args[2:])
            per_name.setdefault(str(args[0]), []).append(t)
        assert sorted(per_name) == sorted(OSCELETON_NAMES.values())  # all 20 joints ...
        assert {len(times) for times in per_name.values()} == {PACED_POSES}  # ... of every pose, once
        heads = per_name["head"]
        rate = (len(heads) - 1) / (heads[-1] - heads[0])
        assert 0.85 * POSE_RATE <= rate <= 1.15 * POSE_RATE, f"{rate:.1f} poses/s through the bridge"
        assert network.processes.stop("osc-rate") == 0
    finally:
        publishers.close()
        server.shutdown()
        server.server_close()


def test_depthpose_osc_smooth_sends_smoothed_joints(network):
    """Two bridges on the same noisy poses of a still person, raw and --smooth, to two python-osc
    servers: the smoothed joints jitter >= 3x less (raw coordinates: metres)."""
    n = 60
    joints: dict[str, list[tuple]] = {"raw": [], "smooth": []}
    lock = threading.Lock()
    servers = {}

    def receiver(name: str):
        def on_joint(address: str, *args: object) -> None:
            with lock:
                joints[name].append(args)

        return on_joint

    for name in joints:
        dispatcher = Dispatcher()
        dispatcher.map("/joint", receiver(name))
        servers[name] = ThreadingOSCUDPServer(("127.0.0.1", 0), dispatcher)
        serve = threading.Thread(target=servers[name].serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
        serve.start()
    publishers = Publishers(network.session)
    for name, extra in (("raw", ()), ("smooth", ("--smooth",))):
        port = servers[name].server_address[1]
        network.processes.start(
            f"osc-{name}", "osc", "--target", f"127.0.0.1:{port}", "--camera-id", "oscsmooth",
            "--coordinates", "raw", "--connect", network.endpoint, *extra,
        )  # fmt: skip
    try:
        seq = 0

        def both_bridged() -> bool:
            nonlocal seq
            publishers.pose(noisy_still_pose("oscsmooth", seq))
            seq += 1
            time.sleep(0.05)
            with lock:
                return all(joints.values())

        wait_until(both_bridged, RECEIVE_S, "both bridges' first /joint", poll_s=0.0)
        time.sleep(0.5)
        with lock:
            for got in joints.values():
                got.clear()
        for k in range(n):  # a new stream (8): both filters start on its first pose
            publishers.pose(noisy_still_pose("oscsmooth", k, stream=8))
            time.sleep(1 / 60)

        def all_arrived() -> bool:
            with lock:
                return all(len(got) >= 20 * n for got in joints.values())

        wait_until(all_arrived, RECEIVE_S, f"{n} poses at both servers")
        with lock:
            positions = {
                name: np.array([args[2:] for args in got[: 20 * n]], dtype=np.float64).reshape(n, 20, 3)
                for name, got in joints.items()
            }
        ratio = jitter_m(positions["raw"][15:]) / jitter_m(positions["smooth"][15:])
        assert ratio >= 3.0, ratio
        np.testing.assert_allclose(positions["smooth"][0], positions["raw"][0], atol=1e-6)  # float32 on the wire
        for name in joints:
            assert network.processes.stop(f"osc-{name}") == 0
    finally:
        publishers.close()
        for server in servers.values():
            server.shutdown()
            server.server_close()


def test_two_people_of_one_camera_are_two_users_numbered_as_osceleton_does():
    """Each person is a user with the smallest free number; a detected one is announced without a
    skeleton; a lost one frees their number for the next person."""

    def frame(seq, people, *events, person=1, offset_m=0.0):
        message = pose_message("duo", seq, person=person, people=people, offset_m=offset_m)
        return SkeletonPose.from_message(dataclasses.replace(message, events=tuple(events)))

    def sent(pose, now):
        return [messages(p)[0] for p in bridge.packets(pose, now=now)]

    both = (PersonInView(5, "tracked", (0.0, 0.0, 3.0)), PersonInView(7, "tracked", (0.8, 0.0, 3.0)))
    bridge = OscBridge(("127.0.0.1", 9), settings=OscSettings(bundle=False))
    with bridge:
        first = sent(frame(0, both, PersonEvent("appeared", 5), PersonEvent("appeared", 7), person=5), 0.0)
        assert first[:3] == [("/new_user", [1]), ("/new_user", [2]), ("/new_skel", [1])]
        assert {args[1] for _, args in first[3:]} == {1} and len(first) == 23
        second = sent(
            frame(0, both, PersonEvent("appeared", 5), PersonEvent("appeared", 7), person=7, offset_m=0.8), 0.0
        )
        assert second[0] == ("/new_skel", [2]) and {args[1] for _, args in second[1:]} == {2}  # events once a frame
        hands = {args[1]: args[2:] for _, args in first[3:] + second[1:] if args[0] == "r_hand"}
        np.testing.assert_allclose(hands[1], osc_coordinates(waving_joints(0)[11]), rtol=1e-6)
        np.testing.assert_allclose(hands[2], osc_coordinates(waving_joints(0)[11] + [0.8, 0, 0]), rtol=1e-6)
        # Person 5 leaves; person 9 comes, seen but not tracked (max people): announced, no joints.
        later = (PersonInView(7, "tracked", (0.8, 0.0, 3.0)), PersonInView(9, "detected", (2.0, 0.0, 4.0)))
        third = sent(frame(1, later, PersonEvent("appeared", 9), PersonEvent("lost", 5), person=7, offset_m=0.8), 0.1)
        assert third[:2] == [("/new_user", [3]), ("/lost_user", [1])]  # (events come appeared first, lost last)
        assert {args[1] for _, args in third[2:]} == {2} and len(third) == 22
        nobody = sent(SkeletonPose.from_message(pose_message("duo", 2, has_person=False)), 0.2)
        assert sorted(nobody) == [("/lost_user", [2]), ("/lost_user", [3])]
        assert bridge.user("duo", 11) == 1  # the smallest free number again
