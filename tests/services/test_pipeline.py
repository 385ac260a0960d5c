"""The services across processes over real zenoh sessions on loopback.

One router and one set of features/lookup/fusion services per camera serve the module;
capture runs per test.  Comparisons with the in-process tracker use capture's ``max``
pace (one frame in flight), so every frame reaches every stage and the lookup follows the
final pose of the frame before, exactly the data flow of ``Tracker.track``.
"""

from __future__ import annotations

import dataclasses
import subprocess

import msgpack
import numpy as np
import pytest
from service_harness import START_TIMEOUT_S, Network, PoseCollector, Processes, wait_until

from depthpose import bus
from depthpose.camera import SR4000, Intrinsics
from depthpose.cli import main
from depthpose.messages import FeaturesMessage, FrameMessage, decode, encode
from depthpose.recording import Recording
from depthpose.services.supervisor import depthpose_argv
from depthpose.smoothing import OneEuroFilter, OneEuroSettings
from depthpose.tracker.database import PoseDatabase
from depthpose.tracker.multi import MultiTracker
from depthpose.tracker.tracker import no_person_estimate

#: Poses through the services equal the in-process tracker's to this (metres): both run the
#: same floating-point operations on the same inputs (arrays travel as raw bytes, float64
#: stays float64), so nothing but bit-equality is expected; the tolerance only states it.
JOINT_TOLERANCE_M = 1e-9

#: Fusion's wait for the database hypothesis here: generous, so that a machine busy with
#: other work cannot turn a frame local-only and break the comparison.
HYPOTHESIS_TIMEOUT_MS = "3000"


@pytest.fixture(scope="module")
def network(tmp_path_factory, data_dir, small_db):
    processes = Processes(tmp_path_factory.mktemp("logs"), data_dir)
    try:
        net = Network(processes)
        net.db = small_db
        start_pipeline(net, "a")
        yield net
        net.close()
    finally:
        processes.stop_all()


@pytest.fixture(autouse=True)
def module_processes_only(network):
    """After each test, the module's services as they were: a failed test's capture stopped,
    a service it killed started again."""
    names = set(network.processes.running)
    yield
    network.processes.keep_only(names)
    network.wait_alive("a")


def start_pipeline(net: Network, camera: str) -> None:
    net.service("features", camera)
    net.service("lookup", camera, "--db", str(net.db))
    net.service("fusion", camera, "--hypothesis-timeout-ms", HYPOTHESIS_TIMEOUT_MS)
    net.wait_alive(camera)


def people_estimates(body, database, recording: Recording) -> list[dict[int, object]]:
    """The in-process tracker's estimates of every tracked person in each frame, by id."""
    tracker = MultiTracker(body, database)
    return [
        {
            p.id: p.estimate
            for p in tracker.track(f.depth, recording.intrinsics, recording.background, t=f.index / 30).tracked
        }
        for f in recording
    ]


def nearest_estimates(body, database, recording: Recording) -> list:
    """The in-process tracker's estimates of the nearest tracked person in each frame (the one
    person of these clips), as the services find and track people."""
    tracker = MultiTracker(body, database)
    estimates = []
    for frame in recording:
        people = tracker.track(frame.depth, recording.intrinsics, recording.background, t=frame.index / 30).tracked
        estimates.append(people[0].estimate if people else no_person_estimate(None))
    return estimates


@pytest.fixture(scope="module")
def in_process(body, small_db, clips):
    """The in-process tracker's estimates on each clip."""
    database = PoseDatabase.load(small_db)
    return [nearest_estimates(body, database, Recording.load(path)) for path in clips]


def frame_by_frame(net: Network, camera: str, recording) -> None:
    net.service(
        "capture",
        camera,
        "--recording",
        str(recording),
        "--pace",
        "max",
        "--no-loop",
        "--wait-for",
        "features",
        "lookup",
        "fusion",
    )


def assert_same_as_in_process(poses, estimates, camera: str, *, atol: float = JOINT_TOLERANCE_M) -> None:
    assert [p.seq for p in poses] == list(range(len(estimates)))
    assert {p.camera for p in poses} == {camera} and len({p.stream for p in poses}) == 1
    for pose, est in zip(poses, estimates):
        assert pose.has_person == est.has_person and pose.winner == est.winner
        assert pose.states == est.states and pose.note == est.note
        assert not pose.local_only
        np.testing.assert_allclose(pose.joints, est.joints, rtol=0, atol=atol)
        np.testing.assert_allclose(pose.pose.rotations, est.pose.rotations, rtol=0, atol=1e-3 * atol)
        assert pose.latency_ms > 0 and pose.timings_ms["total"] > 0


def test_a_stage_reports_starting_until_its_first_output(network, clips, capsys):
    """A features instance that has had no frame yet says so (metrics ``starting``, a log line
    naming its kernels); its first output ends it, with the start-up cost logged."""
    network.service("features", "cold")
    network.wait_alive("cold", services=("features",))
    (metrics,) = wait_until(lambda: bus.query_metrics(network.session, "cold", "features"), 10.0, "metrics")
    assert metrics.starting.startswith("no output yet after ") and "kernels" in metrics.starting
    log = network.processes.log("features-cold")
    assert "features[cold] starting: the first frame runs the point-cloud and geodesic-extrema kernels" in log
    assert main(["health", "features", "--camera-id", "cold", "--connect", network.endpoint]) == 1
    assert " starting: no output yet after " in capsys.readouterr().out  # the container check says so too
    network.service("capture", "cold", "--recording", str(clips[0]), "--wait-for", "features")

    def warm():
        found = bus.query_metrics(network.session, "cold", "features")
        return found and not found[0].starting and found[0]

    metrics = wait_until(warm, START_TIMEOUT_S, "features' first output")
    assert metrics.counters["published"] > 0
    assert "features[cold]: first output " in network.processes.log("features-cold")
    wait_until(lambda: bus.query_metrics(network.session, "cold", "capture"), 10.0, "capture's metrics")
    assert not bus.query_metrics(network.session, "cold", "capture")[0].starting  # it published
    assert main(["health", "features", "capture", "--camera-id", "cold", "--connect", network.endpoint]) == 0


def test_poses_through_the_services_equal_the_in_process_tracker(network, clips, in_process):
    with PoseCollector(network.session, "a") as poses:
        frame_by_frame(network, "a", clips[0])
        n = len(in_process[0])
        poses.wait_for(lambda ps: len(ps) >= n, START_TIMEOUT_S, f"{n} poses")
        assert network.processes.running["capture-a"].wait(timeout=30) == 0
    assert_same_as_in_process(poses.poses, in_process[0], "a")
    # Both hypotheses took part: the lookup's reached fusion for every frame, and the first
    # frame, fused twice from the database pose alone at first (no previous pose), equals the
    # in-process tracker's, so the database pose crossed the wire intact.
    assert not any(p.local_only for p in poses.poses)


def test_a_tilted_camera_through_the_services_is_levelled_as_in_process(network, tilted_clip, body, small_db):
    """The features stage levels the camera looking down 15 degrees (``to_camera`` in its
    messages), the poses come out in the camera's frame as the in-process tracker's.  Not bit
    for bit: lookup follows the published pose, which is turned into the camera's frame and
    back (1e-16 m), where the in-process tracker keeps the level one."""
    estimates = nearest_estimates(body, PoseDatabase.load(small_db), Recording.load(tilted_clip))
    features = []
    subscriber = network.session.declare_subscriber(
        bus.features_key("a"), lambda sample: features.append(decode(sample.payload.to_bytes(), FeaturesMessage))
    )
    try:
        with PoseCollector(network.session, "a") as poses:
            frame_by_frame(network, "a", tilted_clip)
            poses.wait_for(lambda ps: len(ps) >= len(estimates), START_TIMEOUT_S, f"{len(estimates)} poses")
            assert network.processes.running["capture-a"].wait(timeout=30) == 0
    finally:
        subscriber.undeclare()
    assert_same_as_in_process(poses.poses, estimates, "a", atol=1e-6)
    assert len(features) == len(estimates) and all(len(f.tracked) == 1 for f in features)
    tilt = np.degrees(np.arccos([f.tracked[0].to_camera[1, 1] for f in features]))
    assert np.allclose(tilt, 15.0, atol=1.5), tilt


def test_two_people_through_the_services_are_two_poses_a_frame_as_in_process(network, two_people_clip, body, small_db):
    """A frame of two people is two pose messages, one per person id, each person's joints those
    of the in-process tracker's; the people and events travel with them."""
    recording = Recording.load(two_people_clip)
    estimates = people_estimates(body, PoseDatabase.load(small_db), recording)
    assert all(len(e) == 2 for e in estimates)
    with PoseCollector(network.session, "a") as poses:
        frame_by_frame(network, "a", two_people_clip)
        poses.wait_for(lambda ps: len(ps) >= 2 * len(estimates), START_TIMEOUT_S, f"{2 * len(estimates)} poses")
        assert network.processes.running["capture-a"].wait(timeout=30) == 0
    by_frame: dict[int, dict[int, object]] = {}
    for pose in poses.poses:
        by_frame.setdefault(pose.seq, {})[pose.person] = pose
    assert sorted(by_frame) == list(range(len(estimates)))
    for seq, expected in enumerate(estimates):
        got = by_frame[seq]
        assert set(got) == set(expected) == {1, 2}
        for person, estimate in expected.items():
            np.testing.assert_allclose(got[person].joints, estimate.joints, rtol=0, atol=JOINT_TOLERANCE_M)
            assert sorted((p.id, p.state) for p in got[person].people) == [(1, "tracked"), (2, "tracked")]
    first = by_frame[0][1]
    assert [(e.kind, e.person) for e in first.events] == [
        ("appeared", 1),
        ("appeared", 2),
        ("tracked", 1),
        ("tracked", 2),
    ]
    # Person 1, the nearest at the start, is the boxer on the camera's left (+X).
    assert by_frame[0][1].joints[0, 0] > 0 > by_frame[0][2].joints[0, 0]


def test_two_cameras_at_once_stay_separate(network, clips, in_process):
    start_pipeline(network, "b")
    with PoseCollector(network.session, "a") as poses_a, PoseCollector(network.session, "b") as poses_b:
        frame_by_frame(network, "a", clips[0])
        frame_by_frame(network, "b", clips[1])
        for poses, estimates in ((poses_a, in_process[0]), (poses_b, in_process[1])):
            poses.wait_for(lambda ps: len(ps) >= len(estimates), START_TIMEOUT_S, "the poses of both cameras")
        for camera in "ab":
            assert network.processes.running[f"capture-{camera}"].wait(timeout=30) == 0
    # Each camera's poses are its own clip's, as the tracker alone on that clip finds them:
    # no frame, feature, hypothesis or previous pose crossed over.
    assert_same_as_in_process(poses_a.poses, in_process[0], "a")
    assert_same_as_in_process(poses_b.poses, in_process[1], "b")
    assert not np.allclose(poses_a.poses[-1].joints, poses_b.poses[-1].joints, atol=0.05)
    for service in ("features", "lookup", "fusion"):
        assert network.metrics(service, "b").counters["published"] == len(in_process[1])


def test_fusion_smooths_its_published_joints_when_its_configuration_says_so(network, clips, in_process, tmp_path):
    """[fusion] smoothing = "one-euro" in the configuration file: the published joints are the
    in-process tracker's through a One Euro filter of those settings; the tracker itself (the
    rotations, the winners) is unchanged."""
    config = tmp_path / "depthpose.toml"
    config.write_text('[fusion]\nsmoothing = "one-euro"\nsmoothing-min-cutoff = 0.5\nsmoothing_beta = 3\n')
    network.service("features", "s")
    network.service("lookup", "s", "--db", str(network.db))
    network.service("fusion", "s", "--hypothesis-timeout-ms", HYPOTHESIS_TIMEOUT_MS, "--config", str(config))
    network.wait_alive("s")
    with PoseCollector(network.session, "s") as poses:
        frame_by_frame(network, "s", clips[0])
        n = len(in_process[0])
        poses.wait_for(lambda ps: len(ps) >= n, START_TIMEOUT_S, f"{n} poses")
        assert network.processes.running["capture-s"].wait(timeout=30) == 0
    local = OneEuroFilter(OneEuroSettings(min_cutoff=0.5, beta=3.0))
    moved = 0.0
    for pose, est in zip(poses.poses, in_process[0]):
        assert pose.winner == est.winner and pose.states == est.states
        np.testing.assert_allclose(pose.pose.rotations, est.pose.rotations, rtol=0, atol=1e-12)
        expected = local(est.joints, pose.t_capture_ns / 1e9) if est.has_person else est.joints
        np.testing.assert_allclose(pose.joints, expected, rtol=0, atol=JOINT_TOLERANCE_M)
        moved = max(moved, float(np.nanmax(np.abs(pose.joints - est.joints))))
    assert moved > 1e-3  # the smoothing did change the joints


def _counts(net: Network, service: str, camera: str) -> tuple[dict, dict]:
    m = net.metrics(service, camera)
    return m.counters, m.rejected


def _empty_frame(**changes) -> FrameMessage:
    """A valid frame of camera "a" with no reading (no person), with ``changes``."""
    frame = FrameMessage(
        camera="a",
        stream=1,
        seq=0,
        t_capture_ns=1,
        intrinsics=SR4000,
        depth=np.zeros(SR4000.shape, np.uint16),
        background_id=0,
    )
    return dataclasses.replace(frame, **changes)


def test_malformed_and_wrong_version_messages_are_rejected_and_counted(network):
    frame = _empty_frame()
    good = encode(frame)
    wire = msgpack.unpackb(good)
    wrong_version = msgpack.packb({**wire, "schema": 99})
    wrong_dtype = msgpack.packb({**wire, "depth": {**wire["depth"], "dtype": "<f4"}})
    other_camera = encode(dataclasses.replace(frame, camera="zz"))
    features = encode(FeaturesMessage(camera="a", stream=1, seq=0, t_capture_ns=1, tracked=()))
    features_v2 = msgpack.packb({**msgpack.unpackb(features), "schema": 2})  # one person, before ids: not read
    sends = [  # (key, payload, services that must reject it, reason)
        ("frame", b"\xc1 not msgpack", ["features"], "malformed"),
        ("frame", msgpack.packb([1, 2, 3]), ["features"], "malformed"),
        ("frame", good[:-100], ["features"], "malformed"),
        ("frame", wrong_version, ["features"], "schema"),
        ("frame", wrong_dtype, ["features"], "array"),
        ("frame", other_camera, ["features"], "camera"),
        ("features", features_v2, ["lookup", "fusion"], "schema"),
        ("hypothesis", b"\x00\x01", ["fusion"], "malformed"),
        ("pose", msgpack.packb({"schema": 1, "type": "pose"}), ["lookup"], "field"),
    ]
    for key, payload, services, reason in sends:
        before = {s: _counts(network, s, "a") for s in services}
        network.session.put(f"depthpose/a/{key}", payload)
        for s in services:

            def counted():
                counters, rejected = _counts(network, s, "a")
                return (
                    rejected.get(reason, 0) == before[s][1].get(reason, 0) + 1
                    and counters.get(f"{key}_rejected", 0) == before[s][0].get(f"{key}_rejected", 0) + 1
                )

            wait_until(counted, 10.0, f"{s} to count a {reason} {key} message")
    # A valid frame the library refuses (641 pixels wide: downsampled 2x2 by default, which
    # must divide the size) is logged and counted as an error; the service goes on.
    odd = Intrinsics(600.0, 600.0, 320.0, 240.0, 641, 481)
    errors = _counts(network, "features", "a")[0].get("errors", 0)
    network.session.put(
        "depthpose/a/frame", encode(dataclasses.replace(frame, intrinsics=odd, depth=np.zeros(odd.shape, np.uint16)))
    )
    wait_until(
        lambda: _counts(network, "features", "a")[0].get("errors", 0) == errors + 1,
        10.0,
        "features to count a frame it could not process",
    )
    # The services keep running: their tokens are there, and a valid frame still goes through;
    # a copy of a frame already taken (the same place in its stream) is stale, dropped and counted.
    network.wait_alive("a")
    counters = _counts(network, "features", "a")[0]
    published, stale = counters.get("published", 0), counters.get("frame_stale", 0)
    network.session.put("depthpose/a/frame", good)  # seq 0 again: the odd frame's
    wait_until(
        lambda: _counts(network, "features", "a")[0].get("frame_stale", 0) == stale + 1,
        10.0,
        "features to drop a stale copy",
    )
    network.session.put("depthpose/a/frame", encode(dataclasses.replace(frame, seq=1)))
    wait_until(
        lambda: _counts(network, "features", "a")[0].get("published", 0) == published + 1,
        10.0,
        "features to process a valid frame after the bad ones",
    )


def test_frames_naming_a_background_nobody_serves_are_dropped_without_asking_each_time(network):
    # features asks capture for a background it does not hold; when none is served, the frames
    # that name it are dropped at once for BACKGROUND_RETRY_S, not each after a query.
    frame = _empty_frame(stream=7, background_id=77)
    counters = _counts(network, "features", "a")[0]
    dropped, queries = counters.get("frame_no_background", 0), counters.get("background_queries", 0)
    for k in range(4):
        network.session.put("depthpose/a/frame", encode(dataclasses.replace(frame, seq=k)))
        wait_until(
            lambda k=k: _counts(network, "features", "a")[0].get("frame_no_background", 0) == dropped + k + 1,
            10.0,
            "features to drop a frame whose background nobody serves",
        )
    assert _counts(network, "features", "a")[0].get("background_queries", 0) == queries + 1


def test_without_the_lookup_poses_flow_local_only_and_return_with_it(network, clips):
    with PoseCollector(network.session, "a") as poses:
        network.service(
            "capture",
            "a",
            "--recording",
            str(clips[0]),
            "--fps",
            "15",
            "--loop",
            "--wait-for",
            "features",
            "lookup",
            "fusion",
            name="capture-a-live",
        )
        poses.wait_for(
            lambda ps: any(not p.local_only for p in ps), START_TIMEOUT_S, "a pose with the database hypothesis"
        )
        network.processes.kill("lookup-a")
        n0 = len(poses.poses)
        first = poses.wait_for(
            lambda ps: next((i for i in range(n0, len(ps)) if ps[i].local_only), None),
            10.0,
            "a local-only pose after the lookup died",
        )
        after = poses.wait_for(
            lambda ps: ps[first : first + 10] if len(ps) >= first + 10 else None,
            10.0,
            "poses to keep flowing without the lookup",
        )
        assert all(p.local_only and "no lookup service" in p.note and p.has_person for p in after)
        network.service("lookup", "a", "--db", str(network.db))
        n1 = len(poses.poses)
        poses.wait_for(
            lambda ps: any(not p.local_only for p in ps[n1:]),
            START_TIMEOUT_S,
            "database hypotheses back after the lookup restarted",
        )
        assert network.processes.stop("capture-a-live") == 0
    assert network.metrics("fusion", "a").counters["local_only"] >= 10


def test_watch_prints_the_poses_arriving(network, clips):
    network.service(
        "capture",
        "a",
        "--recording",
        str(clips[0]),
        "--fps",
        "15",
        "--loop",
        "--wait-for",
        "features",
        "lookup",
        "fusion",
        name="capture-a-watch",
    )
    with PoseCollector(network.session, "a") as poses:
        poses.wait_for(lambda ps: len(ps) >= 3, START_TIMEOUT_S, "poses")
    watch = subprocess.run(
        depthpose_argv("watch", "--connect", network.endpoint, "--camera-id", "a", "--seconds", "2.5"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert network.processes.stop("capture-a-watch") == 0
    assert watch.returncode == 0, watch.stderr
    lines = watch.stdout.splitlines()
    assert lines[0].startswith("live: ") and "features a." in lines[0] and "fusion a." in lines[0]
    rates = [float(line.split()[1]) for line in lines[1:] if line.startswith("a: ")]
    assert len(rates) >= 2 and all(5 < r < 25 for r in rates), watch.stdout  # about 15 poses/s
    assert "latency p50" in lines[1] and "person 100%" in lines[1]
    assert "frames/s, people: 1 tracked, 0 more in view)" in lines[1]
