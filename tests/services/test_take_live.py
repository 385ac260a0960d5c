"""A live BVH take from the running system: `depthpose watch --camera-id C --bvh take.bvh` over real
zenoh sessions on loopback (a router, the features, lookup and fusion services, capture of a
simulated clip), read back with an independent BVH reader (tests/bvh_harness.py)."""

from __future__ import annotations

import numpy as np
import pytest
from service_harness import START_TIMEOUT_S, Network, PoseCollector, Processes, wait_until

from bvh_harness import bvh_joint_positions
from depthpose.cli import main
from depthpose.orientations import rotate
from depthpose.recording import Recording
from depthpose.skeleton import JOINT_NAMES

#: The take's joints lie this close to the poses' (metres): the issue's target.
ROUND_TRIP_M = 0.005
CAMERA = "take"
#: Capture's options of the warm-up: one frame in flight, the next when its pose is back.
WARM_UP = ("--pace", "max", "--no-loop", "--pose-timeout", "120", "--wait-for", "features", "lookup", "fusion")


@pytest.fixture(scope="module")
def network(tmp_path_factory, data_dir, small_db, clips):
    processes = Processes(tmp_path_factory.mktemp("take-logs"), data_dir)
    try:
        net = Network(processes)
        net.service("features", CAMERA)
        net.service("lookup", CAMERA, "--db", str(small_db))
        net.service("fusion", CAMERA, "--hypothesis-timeout-ms", "3000")
        net.wait_alive(CAMERA)
        # Warm up: every frame of the other clip through the pipeline, so that the kernels are
        # compiled (or loaded) before the take, which runs at the capture's real pace.
        with PoseCollector(net.session, CAMERA) as warm:
            capture = net.service("capture", CAMERA, "--recording", str(clips[1]), *WARM_UP, name="warm-up")
            assert capture.wait(timeout=300) == 0
            warm.wait_for(lambda p: p, START_TIMEOUT_S, "the warm-up's poses")
        yield net
        net.close()
    finally:
        processes.stop_all()


def test_watch_records_the_running_systems_poses_as_a_bvh_take(network, clips, tmp_path):
    out = tmp_path / "take.bvh"
    frames = len(Recording.load(clips[0]))
    with PoseCollector(network.session, CAMERA) as collector:
        network.processes.start(
            "watch",
            "watch",
            "--connect",
            network.endpoint,
            "--camera-id",
            CAMERA,
            "--bvh",
            str(out),
            "--bvh-per-frame-bones",
            "--seconds",
            "300",  # a bound only: stopped below (SIGTERM) once every pose came
        )
        wait_until(lambda: "live: " in network.processes.log("watch"), START_TIMEOUT_S, "watch to connect")
        network.service(
            "capture",
            CAMERA,
            "--recording",
            str(clips[0]),
            "--no-loop",  # at the recording's real pace (30 fps): frames may be dropped under load
        )
        collector.wait_for(lambda p: p and p[-1].seq == frames - 1, START_TIMEOUT_S, "the last frame's pose")
        poses = [p for p in collector.poses if p.stream == collector.poses[-1].stream]
    assert network.processes.stop("watch") == 0
    log = network.processes.log("watch")
    first = poses[0].seq
    assert f"wrote {out}: {CAMERA}, {frames - first} frames at " in log
    assert all(p.orientations is not None for p in poses)

    positions, frame_time, mocap = bvh_joint_positions(out.read_text())
    # One frame per captured frame (a dropped one holds the pose before it), at the capture rate.
    assert mocap.nframes == frames - first and frame_time == pytest.approx(1 / 30, rel=0.05)
    bvh = np.stack([positions[n] for n in JOINT_NAMES], axis=1)[[p.seq - first for p in poses]]  # the pivots
    offsets = np.stack([rotate(p.orientations.absolute, p.orientations.joint_offsets) for p in poses])
    error = np.linalg.norm(bvh + offsets - np.stack([p.joints for p in poses]), axis=2)
    print(f"live BVH take: {len(poses)} poses of {frames} frames, max {1000 * error.max():.4f} mm from their joints")
    assert error.max() < ROUND_TRIP_M
    # The skeleton is the person's: the last pose's bones.
    lengths = poses[-1].orientations.bone_lengths
    for j in range(1, 20):
        offset = np.array(mocap.joint_offset(JOINT_NAMES[j]), dtype=float) * 0.01
        assert np.linalg.norm(offset) == pytest.approx(lengths[j], abs=1e-8)


def test_watch_says_in_one_line_when_no_pose_came_or_the_take_cannot_be_written(network, tmp_path, capsys):
    out = tmp_path / "take.bvh"
    assert (
        main(["watch", "--connect", network.endpoint, "--camera-id", "nobody", "--bvh", str(out), "--seconds", "1"])
        == 1
    )
    assert "--bvh " + str(out) + ": no pose with a person arrived (cameras seen: none); nothing written" in (
        capsys.readouterr().err
    )
    assert not out.exists()
    assert main(["watch", "--connect", network.endpoint, "--bvh", str(tmp_path / "no" / "t.bvh")]) == 2
    assert "does not exist" in capsys.readouterr().err
