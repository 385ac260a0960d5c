"""A camera that stalls: capture, a gateway and a router as processes on loopback; a plug-in camera
whose ``frames()`` blocks for 3 s, then resumes.  Capture stays up and says it is unhealthy (its
metrics' ``problems``, the gateway's ``/health``) while no frame comes for 2 s, and healthy again
with the next frame; a camera that fails ends capture with one line, not a traceback."""

from __future__ import annotations

import os
import re
import threading
import time

import pytest
from gateway_harness import Gateway
from service_harness import START_TIMEOUT_S, Network, Processes, wait_until

from depthpose import bus
from depthpose.messages import MetricsMessage, decode

CAMERA = "stall"

STALLING_CAMERA = """
import time

import numpy as np

from depthpose.camera import SR4000
from depthpose.sources.base import SourceFrame


class StallingCamera:
    intrinsics = SR4000
    background = None

    def __init__(self, options):
        self.before = int(options["before"])
        self.stall_s = float(options["stall_s"])
        self.fail = options.get("fail") == "1"

    def frames(self):
        k = 0
        while True:
            if k == self.before:
                time.sleep(self.stall_s)  # the camera delivers nothing, and blocks
                if self.fail:
                    raise RuntimeError("the camera was unplugged")
            time.sleep(0.05)  # 20 fps
            yield SourceFrame(np.full(SR4000.shape, 1000 + k % 100, np.uint16), t_capture_ns=time.time_ns())
            k += 1

    def close(self):
        pass


def make(options):
    return StallingCamera(options)
"""


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    folder = tmp_path_factory.mktemp("stall")
    (folder / "stalling_camera.py").write_text(STALLING_CAMERA)
    saved = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join([str(folder), *([saved] if saved else [])])  # the plug-in importable
    processes = Processes(folder, None)
    try:
        network = Network(processes)
        gateway = Gateway(processes, network, "--require", "capture", camera=CAMERA)
        yield processes, network, gateway
    finally:
        processes.stop_all()
        if saved is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = saved


class MetricsLog:
    """Every metrics message of the camera's capture, as it arrives."""

    def __init__(self, session) -> None:
        self.messages: list[MetricsMessage] = []
        self._lock = threading.Lock()
        self._subscriber = session.declare_subscriber(bus.metrics_key(CAMERA, "capture"), self._add)

    def _add(self, sample) -> None:
        with self._lock:
            self.messages.append(decode(sample.payload.to_bytes(), MetricsMessage))

    def snapshot(self) -> list[MetricsMessage]:
        with self._lock:
            return list(self.messages)

    def close(self) -> None:
        self._subscriber.undeclare()


def health_check(endpoint: str, capsys) -> tuple[int, str]:
    """``depthpose health capture`` against the test's router: its exit code and what it printed."""
    from depthpose.cli import main

    capsys.readouterr()
    code = main(["health", "capture", "--camera-id", CAMERA, "--connect", endpoint])
    return code, capsys.readouterr().out


def test_a_stalled_camera_makes_capture_unhealthy_and_healthy_again(system, capsys):
    processes, network, gateway = system
    metrics = MetricsLog(network.session)
    try:
        capture = network.service(
            "capture", CAMERA, "--plugin", "stalling_camera:make", "--plugin-option", "before=40", "stall_s=5"
        )
        ok = wait_until(lambda: (r := gateway.get("/health")).status_code == 200 and r, START_TIMEOUT_S, "health 200")
        assert ok.json()["cameras"][0]["unhealthy"] == {}
        # 2 s of frames, then 5 s without: unhealthy from 2 s into the stall until the next frame.
        bad = wait_until(lambda: (r := gateway.get("/health")).status_code == 503 and r, 15.0, "health 503")
        # The container health check says so too (docker-compose's healthcheck runs it).
        code, said_by_check = health_check(network.endpoint, capsys)
        assert code == 1 and "unhealthy: no frame from the source for " in said_by_check, said_by_check
        (problem,) = bad.json()["problems"]
        assert problem.startswith(f"camera {CAMERA}: capture: no frame from the source for ")
        (said,) = bad.json()["cameras"][0]["unhealthy"].values()
        assert said[0].startswith("no frame from the source for ")
        wait_until(lambda: gateway.get("/health").status_code == 200, 15.0, "health 200 again")
        assert health_check(network.endpoint, capsys)[0] == 0
        assert capture.poll() is None  # capture kept running through the stall
        before = network.metrics("capture", CAMERA).counters["published"]
        wait_until(lambda: network.metrics("capture", CAMERA).counters["published"] > before + 5, 10.0, "frames again")
    finally:
        metrics.close()
    seen = metrics.snapshot()
    stalled = [m for m in seen if m.problems]
    assert stalled and not seen[-1].problems and seen[-1].counters["stalls"] == 1
    assert all(m.problems[0].startswith("no frame from the source for ") for m in stalled)
    assert f'depthpose_camera_healthy{{camera="{CAMERA}"}} 1' in gateway.get("/metrics").text
    processes.stop(f"capture-{CAMERA}")
    log = processes.log(f"capture-{CAMERA}")
    assert "no frame from the source for 2.0 s; unhealthy until frames come" in log and "frames again after" in log
    assert "Traceback" not in log


def test_a_camera_that_fails_ends_capture_with_one_line(system):
    processes, network, _ = system
    capture = network.service(
        "capture",
        CAMERA,
        "--plugin",
        "stalling_camera:make",
        "--plugin-option",
        "before=5",
        "stall_s=0.5",
        "fail=1",
        name="capture-fails",
    )
    assert capture.wait(timeout=START_TIMEOUT_S) == 1
    log = processes.log("capture-fails")
    assert "the source failed: RuntimeError: the camera was unplugged" in log
    assert "Traceback" not in log


def test_under_a_supervisor_a_camera_that_blocks_forever_gets_capture_restarted(system, tmp_path):
    """As under ``depthpose up``: /health 503 about 2 s into the stall, capture restarted (the
    camera opened again) 6 s later, by default."""
    from depthpose.services.supervisor import Backoff, ServiceSpec, Supervisor, depthpose_argv

    _, network, gateway = system
    argv = depthpose_argv(
        "service", "capture", "--connect", network.endpoint, "--camera-id", CAMERA,
        "--plugin", "stalling_camera:make", "--plugin-option", "before=20", "stall_s=100000",
    )  # fmt: skip
    with Supervisor([ServiceSpec("capture", argv)], log_dir=tmp_path, backoff=Backoff(initial_s=0.2)) as supervisor:

        def health(status_code: int):
            supervisor.poll()
            return (r := gateway.get("/health")).status_code == status_code and r

        wait_until(lambda: health(200), START_TIMEOUT_S, "health 200: frames")
        bad = wait_until(lambda: health(503), 10.0, "health 503: the camera blocks")
        assert "capture: no frame from the source for " in bad.json()["problems"][0]
        reported = time.monotonic()
        wait_until(lambda: supervisor.poll() or supervisor.restarts["capture"] >= 1, 15.0, "capture restarted")
        assert time.monotonic() - reported < 10.0  # restart_after_s (6 s) after it said so, and a poll
        wait_until(lambda: health(200), START_TIMEOUT_S, "health 200: the camera opened again")
    log = (tmp_path / "capture.log").read_text()
    assert re.search(r"unhealthy for 6\.\d s \(no frame from the source for ", log), log[-2000:]
    assert "exiting for the supervisor to restart it" in log and "Traceback" not in log
