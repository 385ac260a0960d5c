"""Across machines: the services on four hosts that only meet through a real network.

Each host is a Linux network namespace with its own loopback and one veth link to the
router's host (addresses ``10.77.<link>.0/30`` that exist only inside these namespaces; no
default route, no link to the machine's own network)::

    camera  (capture)            10.77.1.2 ---- 10.77.1.1 \\
    tracker (features, lookup)   10.77.2.2 ---- 10.77.2.1  router (depthpose router)
    display (fusion, gateway)    10.77.3.2 ---- 10.77.3.1 /

Every process runs the shipped ``deploy/zenoh`` config of its role with shared memory off, so
every message crosses the veths.  A probe on the display host records the poses it receives
and polls the gateway there.  Cutting the tracker's link (``ip link set ... down``) stops the
poses; restoring it brings the tracking back within seconds, with no process restarted.

Needs root (``ip netns``); skipped otherwise, except under CI, where it fails instead.
Namespaces and links carry the prefix ``dp<pid in hex>`` and are removed at the end, also
when the test fails; ones left by a killed run (its pid gone) are removed at the start.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
from service_harness import START_TIMEOUT_S, Processes, free_port

from depthpose.services.supervisor import depthpose_argv

ZENOH_DIR = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"
PROBE = Path(__file__).resolve().parent / "netns_probe.py"
#: host -> link number; the router's host has an end of every link.
HOSTS: dict[str, int] = {"camera": 1, "tracker": 2, "display": 3}
ROUTER_HOST = "router"
PORT = 7447
CAMERA = "net"
#: The link stays down this long (seconds): longer than the router's BLOCK timeout (1 s in
#: deploy/zenoh/router.json5), so the tracker's sessions are closed and must come back.
OUTAGE_S = 4.0
#: Poses of frames in flight may still arrive this long after the cut (seconds).
DRAIN_S = 1.0
#: Tracking must be back this soon after the link is (seconds): TCP notices the router's
#: closed connection at the client's next keep-alive (every 2.5 s), the client reconnects
#: (first retry 0.2 s) and declares its subscriptions again; a busy 2-core machine adds more.
RESUME_TIMEOUT_S = 15.0
#: After resuming, the poses of this many seconds show the rate is back.
STEADY_S = 3.0

_NAME = re.compile(r"^dp([0-9a-f]+)-(?:router|camera|tracker|display)$")


def ip(*args: str) -> str:
    return subprocess.run(["ip", *args], check=True, capture_output=True, text=True).stdout


def link_address(link: int, host_end: bool) -> str:
    return f"10.77.{link}.{2 if host_end else 1}"


class Hosts:
    """The namespaces and links of one test run (see the module docstring)."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix

    def ns(self, host: str) -> str:
        return f"{self.prefix}-{host}"

    def veth(self, link: int, host_end: bool) -> str:
        return f"{self.prefix}{link}{'h' if host_end else 'r'}"

    def names(self) -> list[str]:
        return [self.ns(h) for h in (ROUTER_HOST, *HOSTS)]

    def create(self) -> None:
        for name in self.names():
            ip("netns", "add", name)
            ip("-n", name, "link", "set", "lo", "up")
        router = self.ns(ROUTER_HOST)
        for host, link in HOSTS.items():
            # Both ends are born inside their namespaces: nothing appears on the machine's side.
            ip(
                "link",
                "add",
                self.veth(link, False),
                "netns",
                router,
                "type",
                "veth",
                "peer",
                "name",
                self.veth(link, True),
                "netns",
                self.ns(host),
            )
            for ns, end in ((router, False), (self.ns(host), True)):
                ip("-n", ns, "addr", "add", f"{link_address(link, end)}/30", "dev", self.veth(link, end))
                ip("-n", ns, "link", "set", self.veth(link, end), "up")

    def set_link(self, host: str, up: bool) -> None:
        ip("-n", self.ns(host), "link", "set", self.veth(HOSTS[host], True), "up" if up else "down")

    def remove(self) -> None:
        """Kill what still runs in the namespaces and delete them (their veths go with them)."""
        present = set(ip("netns", "list").split())
        for name in self.names():
            if name not in present:
                continue
            for pid in ip("netns", "pids", name).split():
                try:
                    os.kill(int(pid), 9)
                except ProcessLookupError:
                    pass
            ip("netns", "delete", name)

    def present(self) -> list[str]:
        """Namespaces and root-namespace links of this run that exist."""
        found = [n for n in ip("netns", "list").split() if n.startswith(self.prefix + "-")]
        return found + [line for line in ip("-o", "link").splitlines() if f": {self.prefix}" in line]


def remove_stale() -> None:
    """Delete the namespaces of earlier runs whose process is gone (a SIGKILLed pytest)."""
    for name in ip("netns", "list").split():
        match = _NAME.match(name)
        if match and not Path(f"/proc/{int(match.group(1), 16)}").exists():
            for pid in ip("netns", "pids", name).split():
                os.kill(int(pid), 9)
            ip("netns", "delete", name)


@contextmanager
def network_hosts():
    if os.geteuid() != 0:
        if os.environ.get("CI"):
            pytest.fail("the multi-host test needs root (ip netns) and CI runs as root")
        pytest.skip("the multi-host test needs root (ip netns)")
    remove_stale()
    hosts = Hosts(f"dp{os.getpid():x}")
    try:
        hosts.create()
        yield hosts
    finally:
        hosts.remove()


class HostProcesses(Processes):
    """:class:`Processes` started inside a host's namespace (``ip netns exec``, which execs)."""

    def __init__(self, log_dir: Path, data_dir: Path, hosts: Hosts) -> None:
        super().__init__(log_dir, data_dir)
        self.hosts = hosts

    def start_on(self, host: str, name: str, argv) -> subprocess.Popen:
        with open(self.log_dir / f"{name}.log", "ab") as out:
            process = subprocess.Popen(
                ("ip", "netns", "exec", self.hosts.ns(host), *argv),
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        self.running[name] = process
        return process

    def depthpose_on(self, host: str, name: str, *args: str) -> subprocess.Popen:
        return self.start_on(host, name, depthpose_argv(*args, data_dir=self.data_dir, verbose=1))

    def service_on(self, host: str, service: str, *args: str) -> subprocess.Popen:
        router = f"tcp/{link_address(HOSTS[host], False)}:{PORT}"
        return self.depthpose_on(
            host,
            service,
            "service",
            service,
            "--connect",
            router,
            "--camera-id",
            CAMERA,
            "--zenoh-config",
            str(ZENOH_DIR / "client.json5"),
            "--no-shared-memory",
            *args,
        )


class Probe:
    """The records of ``netns_probe.py`` as they arrive, each stamped with its arrival."""

    def __init__(self, process: subprocess.Popen) -> None:
        self.process = process
        self.records: list[dict] = []
        self._changed = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.process.stdout:
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue  # a log line of the probe's libraries
            with self._changed:
                self.records.append(record)
                self._changed.notify_all()

    def poses(self, *, after_ns: int = 0, before_ns: int | None = None) -> list[dict]:
        with self._changed:
            return [
                r
                for r in self.records
                if r["kind"] == "pose"
                and r["t_recv_ns"] >= after_ns
                and (before_ns is None or r["t_recv_ns"] < before_ns)
            ]

    def gateway_seqs(self, *, after_ns: int = 0) -> list[int]:
        with self._changed:
            return [
                r["seq"]
                for r in self.records
                if r["kind"] == "gateway" and r["status"] == 200 and r["t_ns"] >= after_ns
            ]

    def wait_for(self, predicate, timeout: float, what: str):
        with self._changed:
            value = self._changed.wait_for(predicate, timeout)
        if not value:
            poses = sum(r["kind"] == "pose" for r in self.records)
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what} ({poses} poses so far)")
        return value


def tracked(poses: list[dict], since_ns: int) -> list[dict]:
    """Poses of frames captured since ``since_ns`` with a person and a database hypothesis."""
    return [p for p in poses if p["t_capture_ns"] >= since_ns and p["has_person"] and not p["local_only"]]


def test_poses_cross_four_hosts_and_tracking_resumes_after_a_link_is_cut(tmp_path, data_dir, small_db, clips):
    with network_hosts() as hosts:
        processes = HostProcesses(tmp_path, data_dir, hosts)
        gateway_port = free_port()
        try:
            processes.depthpose_on(
                ROUTER_HOST,
                "router",
                "router",
                "--listen",
                f"tcp/0.0.0.0:{PORT}",
                "--zenoh-config",
                str(ZENOH_DIR / "router.json5"),
                "--no-shared-memory",
            )
            processes.service_on("tracker", "features")
            processes.service_on("tracker", "lookup", "--db", str(small_db))
            processes.service_on("display", "fusion")
            processes.service_on(
                "display", "gateway", "--host", "127.0.0.1", "--port", str(gateway_port), "--no-depth-preview"
            )
            processes.service_on(
                "camera",
                "capture",
                "--recording",
                str(clips[0]),
                "--fps",
                "15",
                "--wait-for",
                "features",
                "lookup",
                "fusion",
            )
            with open(tmp_path / "probe.log", "ab") as errors:
                probe = Probe(
                    subprocess.Popen(
                        (
                            "ip",
                            "netns",
                            "exec",
                            hosts.ns("display"),
                            sys.executable,
                            str(PROBE),
                            "--connect",
                            f"tcp/{link_address(HOSTS['display'], False)}:{PORT}",
                            "--camera",
                            CAMERA,
                            "--gateway",
                            f"http://127.0.0.1:{gateway_port}/api/v1/cameras/{CAMERA}/pose",
                        ),
                        stdin=subprocess.DEVNULL,
                        stdout=subprocess.PIPE,
                        stderr=errors,
                        text=True,
                    )
                )
            processes.running["probe"] = probe.process

            # Poses with database hypotheses reach the display host, and its gateway serves them.
            probe.wait_for(
                lambda: len(tracked(probe.poses(), 0)) >= 10, START_TIMEOUT_S, "ten tracked poses on the display host"
            )
            probe.wait_for(lambda: probe.gateway_seqs(), 10.0, "the gateway's first pose")
            before = time.time_ns()
            time.sleep(STEADY_S)
            rate_before = len(probe.poses(after_ns=before)) / STEADY_S

            hosts.set_link("tracker", up=False)
            cut = time.time_ns()
            time.sleep(OUTAGE_S)
            during = probe.poses(after_ns=cut + int(DRAIN_S * 1e9))
            hosts.set_link("tracker", up=True)
            restored = time.time_ns()

            probe.wait_for(
                lambda: tracked(probe.poses(), restored),
                RESUME_TIMEOUT_S,
                "tracked poses of new frames after the link came back",
            )
            resumed_after_s = (tracked(probe.poses(), restored)[0]["t_recv_ns"] - restored) / 1e9
            steady = time.time_ns()
            time.sleep(STEADY_S)
            after = probe.poses(after_ns=steady)
            gateway_after = probe.gateway_seqs(after_ns=steady)
            exited = {name: p.returncode for name, p in processes.running.items() if p.poll() is not None}
        finally:
            processes.stop_all()
    assert not hosts.present(), "namespaces or links left behind"

    print(
        f"poses/s before the cut {rate_before:.1f}, after {len(after) / STEADY_S:.1f}; "
        f"tracking back {resumed_after_s:.1f} s after the link"
    )
    assert rate_before >= 5.0  # capture runs at 15 fps
    assert during == [], "poses arrived while the tracker host was cut off"
    assert resumed_after_s < RESUME_TIMEOUT_S
    # Nothing wedged: the rate is back, with database hypotheses, and the gateway follows.
    assert len(after) / STEADY_S >= 0.5 * rate_before
    assert len(tracked(after, steady)) >= 0.5 * len(after)
    assert gateway_after and max(gateway_after) >= after[0]["seq"]
    assert exited == {}, f"processes exited: {exited}"
