"""Latency across hosts: a capture whose wall clock runs 5 s ahead of the other services'.

This test process plays that capture honestly: its frames' capture times and its clock
queryable both read the same skewed clock, as a second machine's would.  Features and fusion
run as processes on this host's clock; fusion measures capture's offset (``bus.ClockOffset``)
and the poses' latency is the real one, not the 5 s difference of the two clocks.
"""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest
from service_harness import START_TIMEOUT_S, Network, PoseCollector, Processes, wait_until

from depthpose import bus
from depthpose.camera import SR4000
from depthpose.messages import FrameMessage, encode

CAMERA = "skew"
SKEW_NS = 5_000_000_000  # capture's clock runs this far ahead


def skewed_now() -> int:
    return time.time_ns() + SKEW_NS


@pytest.fixture(scope="module")
def network(tmp_path_factory, data_dir):
    processes = Processes(tmp_path_factory.mktemp("logs"), data_dir)
    try:
        net = Network(processes)
        yield net
        net.close()
    finally:
        processes.stop_all()


def _serve_skewed_clock(query) -> None:
    query.reply(query.key_expr, struct.pack("<q", skewed_now()))


class _Node(bus.ServiceNode):
    service = "probe"


def test_the_offset_of_a_remote_clock_is_measured_within_its_round_trip(network):
    queryable = network.session.declare_queryable(
        bus.clock_key(CAMERA, "capture", f"{CAMERA}.elsewhere.1"), _serve_skewed_clock
    )
    try:
        with _Node(network.session, bus.NodeSettings(camera=CAMERA)) as node:
            offset, round_trip = bus.ClockOffset(node, "capture").measure()
            assert abs(offset - SKEW_NS) <= round_trip / 2 + 1e6
            # The node's own clock (same host): no offset that could be told from zero.
            clock = bus.ClockOffset(node, "probe")
            wait_until(lambda: clock.round_trip_ns is not None, 10.0, "a measurement of the node's own clock")
            assert clock.offset_ns == 0
    finally:
        queryable.undeclare()


def test_a_capture_clock_ahead_by_seconds_still_gives_a_sane_latency(network):
    network.service("features", CAMERA)
    network.service("fusion", CAMERA)
    network.wait_alive(CAMERA, services=("features", "fusion"))
    queryable = network.session.declare_queryable(
        bus.clock_key(CAMERA, "capture", f"{CAMERA}.elsewhere.1"), _serve_skewed_clock
    )
    publisher = network.session.declare_publisher(bus.frame_key(CAMERA))
    try:
        with PoseCollector(network.session, CAMERA) as poses:
            seq = 0

            def publish_and_check() -> bool:
                nonlocal seq
                frame = FrameMessage(
                    camera=CAMERA,
                    stream=1,
                    seq=seq,
                    t_capture_ns=skewed_now(),
                    intrinsics=SR4000,
                    depth=np.zeros(SR4000.shape, np.uint16),
                    background_id=0,
                )
                publisher.put(encode(frame))
                seq += 1
                time.sleep(0.05)  # 20 frames per second
                return len(poses.poses) >= 10

            wait_until(publish_and_check, START_TIMEOUT_S, "ten poses", poll_s=0.0)
            latest = poses.poses[-5:]  # fusion has measured the offset by now (at start, and per stream)
        for pose in latest:
            assert 0 < pose.latency_ms < 1000, pose.latency_ms  # without the offset: about -5000 ms
            assert pose.t_pose_ns - pose.t_capture_ns == pytest.approx(pose.latency_ms * 1e6)
    finally:
        publisher.undeclare()
        queryable.undeclare()
