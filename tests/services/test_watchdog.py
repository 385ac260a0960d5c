"""A stage that hangs: the watchdog reports it degraded, ``/health`` names it, the supervisor
restarts it, and the poses come back.

The features service runs under a real :class:`Supervisor` (as ``depthpose up`` runs it), from
a command line that makes its first run hang in its step after a few frames (a test-side patch
of ``Inbox.take``, before the service starts; the restarted run does not hang).  Capture streams
a recording through a real router; the gateway is a real process.
"""

from __future__ import annotations

import sys
import types

import pytest
from gateway_harness import Gateway
from service_harness import START_TIMEOUT_S, Network, Processes, wait_until

from depthpose import bus
from depthpose.services.supervisor import Backoff, ServiceSpec, Supervisor

CAMERA = "hang"
#: Frames the first features run handles before its step hangs.
HANG_AFTER = 10
#: The watchdog's timeouts in this test: degraded after 1 s, restarted 3 s later.
WATCHDOG_S, RESTART_AFTER_S = 1.0, 3.0

#: Run ``depthpose ARGS`` with ``Inbox.take`` of the frames hanging after HANG_AFTER frames, once
#: (the marker file tells a restarted run not to hang).
HANGING_MAIN = """
import pathlib, sys, threading
from depthpose import bus
from depthpose.cli import main
marker, after, argv = pathlib.Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3:]
take, taken = bus.Inbox.take, [0]
def hanging_take(self, timeout):
    payload = take(self, timeout)
    if payload is not None and self.name == "frame" and not marker.exists():
        taken[0] += 1
        if taken[0] > after:
            marker.touch()
            threading.Event().wait()  # the step never returns
    return payload
bus.Inbox.take = hanging_take
sys.exit(main(argv))
"""


@pytest.fixture
def system(tmp_path, data_dir, clips):
    processes = Processes(tmp_path, data_dir)
    try:
        network = Network(processes)
        gateway = Gateway(processes, network, "--require", "capture", "features", camera=CAMERA)
        features = ServiceSpec(
            "features",
            (
                sys.executable,
                "-c",
                HANGING_MAIN,
                str(tmp_path / "hung-once"),
                str(HANG_AFTER),
                *("--data", str(data_dir), "-v", "service", "features", "--camera-id", CAMERA),
                *("--connect", network.endpoint, "--watchdog", str(WATCHDOG_S)),
                *("--restart-after", str(RESTART_AFTER_S)),
            ),
        )
        with Supervisor([features], log_dir=tmp_path / "supervised", backoff=Backoff(initial_s=0.2)) as supervisor:
            network.wait_alive(CAMERA, services=("features",))
            processes.start(
                "capture", "service", "capture", "--connect", network.endpoint, "--camera-id", CAMERA,
                "--recording", str(clips[0]), "--fps", "15", "--wait-for", "features",
            )  # fmt: skip
            yield types.SimpleNamespace(network=network, gateway=gateway, supervisor=supervisor, logs=tmp_path)
        gateway.close()
        network.close()
    finally:
        processes.stop_all()


def features_published(network: Network) -> int:
    found = bus.query_metrics(network.session, CAMERA, "features")
    return found[0].counters.get("published", 0) if len(found) == 1 else 0


def test_a_hung_stage_is_degraded_named_by_health_and_restarted(system):
    gw, supervisor = system.gateway, system.supervisor

    def health(status_code: int):
        supervisor.poll()
        r = gw.get("/health")
        return r if r.status_code == status_code and r.json()["status"] != "starting" else None

    wait_until(lambda: health(200), START_TIMEOUT_S, "health 200: features warm, frames flowing")
    # It hangs after HANG_AFTER frames; WATCHDOG_S later it says so, /health names it.
    bad = wait_until(lambda: health(503), 15.0, "health 503: features degraded")
    (problem,) = bad.json()["problems"]
    assert problem.startswith(f"camera {CAMERA}: features: degraded: input but no output for "), problem
    assert list(bad.json()["cameras"][0]["unhealthy"])[0].startswith("features/")
    # RESTART_AFTER_S later it exits for the supervisor, which restarts it.
    wait_until(lambda: supervisor.poll() or supervisor.restarts["features"] >= 1, 15.0, "the restart")
    log = (system.logs / "supervised" / "features.log").read_text()
    assert "unhealthy: degraded: input but no output for" in log
    assert "exiting for the supervisor to restart it" in log
    # The new run works: healthy again, features published again.
    wait_until(lambda: health(200), START_TIMEOUT_S, "health 200 after the restart")
    wait_until(lambda: features_published(system.network) > 0, 10.0, "features again")


def test_the_final_pose_after_lookups_output_does_not_make_it_degraded(tmp_path, data_dir, small_db):
    """Lookup answers a frame, then the frame's final pose arrives and no frame follows (a camera
    that stalls): no output is owed for that pose, so lookup stays healthy (it used to call itself
    degraded and be restarted along with capture)."""
    from gateway_harness import pose_message

    from depthpose.messages import FeaturesMessage, encode

    camera = "quiet"
    processes = Processes(tmp_path, data_dir)
    try:
        network = Network(processes)
        network.service("lookup", camera, "--db", str(small_db), "--watchdog", str(WATCHDOG_S))
        network.wait_alive(camera, services=("lookup",))
        features = FeaturesMessage(camera=camera, stream=7, seq=0, t_capture_ns=1, tracked=())

        def lookup():
            found = bus.query_metrics(network.session, camera, "lookup")
            return found[0] if found else None

        network.session.put(bus.features_key(camera), encode(features))
        wait_until(lambda: (m := lookup()) and m.counters.get("no_person"), 10.0, "lookup's answer")
        network.session.put(bus.pose_key(camera), encode(pose_message(camera, 0, has_person=False)))
        wait_until(lambda: (m := lookup()) and m.counters.get("pose_received"), 10.0, "lookup to get the pose")
        seen = []
        deadline = 3 * WATCHDOG_S
        wait_until(lambda: seen.append(lookup().problems) or len(seen) * 0.2 > deadline, 10.0, "time", poll_s=0.2)
        assert not any(seen), seen  # never degraded
        network.close()
    finally:
        processes.stop_all()
