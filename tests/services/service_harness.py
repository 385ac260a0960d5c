"""Helpers of the service tests: service processes, a router and client session, pose collection.

Every zenoh session here has multicast scouting and gossip off and explicit
``tcp/127.0.0.1`` endpoints on a port picked free for the test module; every process a
test starts is stopped by its pid at teardown.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path

from depthpose import bus
from depthpose.messages import MessageError, MetricsMessage, PoseMessage, decode
from depthpose.services.supervisor import depthpose_argv

#: How long a test waits for services to come up (2-core machine, shared).
START_TIMEOUT_S = 60.0


def free_port() -> int:
    """A TCP port on 127.0.0.1 nobody listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(condition: Callable[[], object], timeout: float, what: str, *, poll_s: float = 0.05):
    """Poll ``condition`` until it returns something true (returned) or fail after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(poll_s)


class Processes:
    """The depthpose processes one test module starts; all stopped at teardown."""

    def __init__(self, log_dir: Path, data_dir: Path) -> None:
        self.log_dir = log_dir
        self.data_dir = data_dir
        self.running: dict[str, subprocess.Popen] = {}
        self.args: dict[str, tuple[str, ...]] = {}  # name -> the arguments it was started with

    def start(self, name: str, *args: str) -> subprocess.Popen:
        """Start ``depthpose ARGS`` as ``name`` (its output in ``<log_dir>/<name>.log``)."""
        assert name not in self.running or self.running[name].poll() is not None, f"{name} runs already"
        with open(self.log_dir / f"{name}.log", "ab") as out:
            process = subprocess.Popen(
                depthpose_argv(*args, data_dir=self.data_dir, verbose=1),
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        self.running[name] = process
        self.args[name] = args
        return process

    def keep_only(self, names: set[str]) -> None:
        """Stop every process not in ``names`` and start again those of ``names`` not running:
        what a test started or killed does not leak into the next one, even when it failed."""
        for name in set(self.running) - names:
            self.stop(name)
        for name in sorted(names - {n for n, p in self.running.items() if p.poll() is None}):
            self.running.pop(name, None)
            self.start(name, *self.args[name])

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text(errors="replace")

    def kill(self, name: str) -> None:
        process = self.running.pop(name)
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=10)

    def stop(self, name: str, timeout: float = 10.0) -> int:
        process = self.running.pop(name)
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
                raise AssertionError(f"{name} did not stop on SIGTERM within {timeout:.0f} s") from None
        return process.returncode

    def stop_all(self) -> None:
        for name in list(self.running)[::-1]:
            process = self.running.pop(name)
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
                try:
                    process.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait()


class Network:
    """A router on a free loopback port, the processes around it and a client session."""

    def __init__(self, processes: Processes) -> None:
        self.processes = processes
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        processes.start("router", "router", "--listen", self.endpoint)
        self.session = bus.open_session(bus.BusSettings(connect=(self.endpoint,)))

    def service(self, service: str, camera: str, *args: str, name: str | None = None) -> subprocess.Popen:
        return self.processes.start(
            name or f"{service}-{camera}", "service", service, "--connect", self.endpoint, "--camera-id", camera, *args
        )

    def alive(self, service: str, camera: str) -> list[str]:
        return [i for _, i in bus.alive_instances(self.session, service, camera=camera)]

    def wait_alive(self, camera: str, services=("features", "lookup", "fusion")) -> None:
        for service in services:
            wait_until(lambda: self.alive(service, camera), START_TIMEOUT_S, f"{service} of {camera}", poll_s=0.2)

    def metrics(self, service: str, camera: str) -> MetricsMessage:
        found = bus.query_metrics(self.session, camera, service)
        assert len(found) == 1, f"expected one {service} of {camera}, got {len(found)}"
        return found[0]

    def close(self) -> None:
        self.session.close()


class PoseCollector:
    """Poses of one camera as they arrive (a callback subscriber of the test's session)."""

    def __init__(self, session, camera: str) -> None:
        self.poses: list[PoseMessage] = []
        self.rejected = 0
        self._changed = threading.Condition()
        self._subscriber = session.declare_subscriber(bus.pose_key(camera), self._add)

    def _add(self, sample) -> None:
        try:
            pose = decode(sample.payload.to_bytes(), PoseMessage)
        except MessageError:
            pose = None
        with self._changed:
            if pose is None:
                self.rejected += 1
            else:
                self.poses.append(pose)
            self._changed.notify_all()

    def wait_for(self, predicate: Callable[[list[PoseMessage]], object], timeout: float, what: str):
        """Wait until ``predicate(poses)`` is true (returns its value) or fail after ``timeout``."""
        with self._changed:
            value = self._changed.wait_for(lambda: predicate(self.poses), timeout)
        if not value:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what} ({len(self.poses)} poses so far)")
        return value

    def close(self) -> None:
        self._subscriber.undeclare()

    def __enter__(self) -> PoseCollector:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
