"""``depthpose bench faults``: the system's reliability figures, against a system it starts itself.

Starts what ``depthpose up`` starts (router, features, lookup, fusion, gateway, capture) on free
loopback ports, capture streaming the simulator through a plug-in that can be made to stall
(:func:`depthpose.bench.faults.stalling_source`), and, once poses flow, measures in turn:

1. **hostile messages**: ``--messages`` mutated and random variants (random bytes, truncations,
   bit flips, fields removed or out of range) of a real message on every key the system uses
   (frame, background, features, hypothesis, pose, each service's metrics), at ``--rate``
   messages per second: the processes and their restarts, each one's resident memory and the
   pose rate (poses of frames captured in the interval, each frame once: fusion's poses of hostile
   features messages that pass the validation carry an old capture time) before, during (the
   sending, at least ``--measure`` seconds) and after, and every rejection the services and the gateway count;
2. **SIGKILL** of each service of ``--kill`` in turn: the time until the supervisor has started it
   again and until poses are back (a pose with a database hypothesis of a frame captured after
   the new process started; for the gateway, its HTTP API serving the pose);
3. **a router restart** (SIGTERM; the supervisor starts it again): the time until poses are back;
4. **a stalled source** (the plug-in blocks): the time until the gateway's ``/health`` is 503,
   until capture is restarted (exit 75 under the supervisor) and until poses are back;
5. **``--cameras`` camera ids**: a pose, a frame and a metrics message for each of that many new
   camera ids to the gateway; its resident memory before and after, and whether it still serves
   the real camera's poses.

Prints a table, writes ``results.json`` and ``results.md`` into ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import signal
import socket
import tempfile
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from depthpose import bus
from depthpose.cli import CommandError, add_data_option, add_database_option, positive_float, positive_int
from depthpose.commands.bench import add_output_option, machine_info, prepare_output_dir, print_table, write_results
from depthpose.messages import FrameMessage, MessageError, MetricsMessage, PoseMessage, decode, encode
from depthpose.services.commands.bench_pipeline import FIRST_POSE_TIMEOUT_S, add_simulated_clip_options, free_port
from depthpose.services.commands.bench_soak import rss_mb
from depthpose.services.commands.up import add_standby_option, up_specs
from depthpose.services.gateway.settings import PIPELINE  # the services whose metrics count rejections

CAMERA_ID = "faults"
#: The services ``--kill`` may name (in the order they are killed by default).
KILLABLE: tuple[str, ...] = ("features", "lookup", "fusion", "capture", "gateway")
#: How long a fault may take to recover before the benchmark gives up on it (seconds).
RECOVERY_TIMEOUT_S = 120.0


def register(benchmarks: argparse._SubParsersAction) -> None:
    parser = benchmarks.add_parser(
        "faults",
        help="reliability: hostile messages, SIGKILLs, a router restart, a stalled camera, 10k camera ids",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--messages", type=positive_int, default=10_000, metavar="N", help="hostile messages per key (default 10000)"
    )
    parser.add_argument(
        "--rate", type=positive_float, default=3000.0, help="hostile messages per second, all keys (default 3000)"
    )
    parser.add_argument(
        "--kill",
        nargs="*",
        choices=KILLABLE,
        default=list(KILLABLE),
        metavar="SERVICE",
        help=f"services to SIGKILL in turn (default all: {' '.join(KILLABLE)})",
    )
    parser.add_argument(
        "--cameras",
        type=positive_int,
        default=10_000,
        metavar="N",
        help="camera ids sent to the gateway (default 10000)",
    )
    parser.add_argument(
        "--measure", type=positive_float, default=5.0, metavar="S", help="pose rate measured over S s (default 5)"
    )
    parser.add_argument(
        "--warmup", type=float, default=10.0, metavar="S", help="left out after the first pose (default 10 s)"
    )
    add_simulated_clip_options(parser, clip_seconds=5.0)
    parser.add_argument("--seed", type=int, default=0, help="seed of the hostile messages (default 0)")
    add_standby_option(parser)
    add_database_option(parser)
    add_data_option(parser)
    add_output_option(parser)
    parser.set_defaults(func=run)


# ----------------------------------------------------------------------------- watching the system


def wait_for(condition: Callable[[], object], timeout: float, what: str, *, poll_s: float = 0.01):
    """Poll ``condition`` until it returns something true (returned); CommandError after ``timeout``."""
    deadline = time.monotonic() + timeout
    while not (value := condition()):
        if time.monotonic() > deadline:
            raise CommandError(f"bench faults: no {what} within {timeout:.0f} s")
        time.sleep(poll_s)
    return value


def _accepts(port: int) -> bool:
    with socket.socket() as probe:
        return probe.connect_ex(("127.0.0.1", port)) == 0


class PoseWatch:
    """The poses of the camera as they arrive: (received monotonic s, capture ns, local-only).

    Only poses from other sessions count: the hostile poses this benchmark puts on the pose key
    (a ``t_capture_ns`` of 2**63 - 1 among them) would otherwise pass for fusion's.
    """

    def __init__(self, session: zenoh.Session) -> None:
        self._rows: list[tuple[float, int, bool]] = []
        self._lock = threading.Lock()
        self._subscriber = session.declare_subscriber(
            bus.pose_key(CAMERA_ID), self._add, allowed_origin=zenoh.Locality.REMOTE
        )

    def _add(self, sample: zenoh.Sample) -> None:
        try:
            pose = decode(sample.payload.to_bytes(), PoseMessage)
        except MessageError:
            return
        with self._lock:
            self._rows.append((time.monotonic(), pose.t_capture_ns, pose.local_only))
            del self._rows[:-50_000]

    def first_after(self, captured_ns: int, *, received_after: float = 0.0) -> float | None:
        """When the first pose with a database hypothesis of a frame captured at or after ``captured_ns``
        (Unix ns, this host's clock: the system runs here) arrived after ``received_after`` (monotonic
        s); None if none yet."""
        with self._lock:
            return next(
                (t for t, c, local in self._rows if c >= captured_ns and t > received_after and not local), None
            )

    def frames_between(self, start_ns: int, end_ns: int) -> int:
        """Frames captured in [start_ns, end_ns) (Unix ns) whose pose arrived, each once."""
        with self._lock:
            return len({c for _, c, _ in self._rows if start_ns <= c < end_ns})

    def close(self) -> None:
        self._subscriber.undeclare()


class System:
    """What ``up`` starts, on free ports, and the benchmark's client session (opened on entering)."""

    session: zenoh.Session
    poses: PoseWatch

    def __init__(self, args: argparse.Namespace, log_dir: Path) -> None:
        from depthpose.services.supervisor import Supervisor

        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.gateway_port = free_port()
        self.stall_file = log_dir / "stall"
        options = [
            f"stall_file={self.stall_file}",
            f"clip={args.motion}",
            f"camera={args.camera}",
            f"seconds={args.clip_seconds}",
            "fps=30",
        ] + ([f"data={args.data}"] if args.data else [])
        capture = ["--source", "plugin:depthpose.bench.faults:stalling_source", "--plugin-option", *options]
        specs = up_specs(
            endpoint=self.endpoint,
            camera_id=CAMERA_ID,
            capture_args=capture,
            db=args.db,
            data_dir=args.data,
            http_port=self.gateway_port,
            standby=args.standby,
        )
        self.supervisor = Supervisor(specs, log_dir=log_dir)
        self._stop = threading.Event()
        self._watcher = threading.Thread(target=self.supervisor.run, args=(self._stop.is_set,), daemon=True)

    def __enter__(self) -> System:
        self.supervisor.start()
        self._watcher.start()
        port = int(self.endpoint.rsplit(":", 1)[1])
        wait_for(lambda: _accepts(port), FIRST_POSE_TIMEOUT_S, "router", poll_s=0.1)
        self.session = bus.open_session(bus.BusSettings(connect=(self.endpoint,)))
        self.poses = PoseWatch(self.session)
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._watcher.join()
        if hasattr(self, "session"):
            self.poses.close()
            self.session.close()
        self.supervisor.stop()
        self.stall_file.unlink(missing_ok=True)

    # --- figures

    def pid(self, name: str) -> int:
        """The pid of a running service."""
        pid = self.supervisor.pids()[name]
        if pid is None:
            raise CommandError(f"bench faults: {name} is not running")
        return pid

    def memory(self) -> dict[str, float]:
        return {n: mb for n, pid in self.supervisor.pids().items() if pid is not None and (mb := rss_mb(pid))}

    def metrics(self) -> dict[str, MetricsMessage]:
        return {m.service: m for m in bus.query_metrics(self.session, CAMERA_ID)}

    def pose_rate(self, seconds: float, *, since_ns: int | None = None) -> float:
        """Poses per second of the frames captured from ``since_ns`` (Unix ns; default now) until
        ``seconds`` after it, once their poses had a moment to arrive."""
        start = time.time_ns() if since_ns is None else since_ns
        end = start + round(seconds * 1e9)
        time.sleep(max(0.0, (end - time.time_ns()) / 1e9) + 0.5)  # the interval, and its last poses' way
        return self.poses.frames_between(start, end) / seconds

    def http(self, path: str) -> tuple[int, dict | None]:
        """(status, JSON body) of a GET on the gateway; (0, None) when it does not answer."""
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{self.gateway_port}{path}", timeout=2) as r:
                return r.status, json.loads(r.read())
        except urllib.error.HTTPError as exc:
            return exc.code, None
        except (urllib.error.URLError, OSError, ValueError):
            return 0, None

    def serves_pose(self, after_seq: int = -1) -> int | None:
        """The seq of the pose the gateway serves, if newer than ``after_seq``."""
        status, body = self.http(f"/api/v1/cameras/{CAMERA_ID}/pose")
        seq = body.get("seq") if status == 200 and body else None
        return seq if isinstance(seq, int) and seq > after_seq else None

    def wait_steady(self) -> None:
        """Until poses with a database hypothesis flow (of frames captured from now on) and every
        standby is ready again (a standby's warm-up takes CPU the part measured would want)."""
        wait_for(self.supervisor.standbys_ready, RECOVERY_TIMEOUT_S, "the standbys ready", poll_s=0.05)
        since, now = time.time_ns(), time.monotonic()
        wait_for(lambda: self.poses.first_after(since, received_after=now), RECOVERY_TIMEOUT_S, "poses", poll_s=0.05)

    def restarted(self, name: str, old_pid: int) -> tuple[float, int]:
        """Wait until ``name`` runs as another process than ``old_pid``: (monotonic s, Unix ns) of then."""
        wait_for(lambda: self.supervisor.pids()[name] not in (None, old_pid), RECOVERY_TIMEOUT_S, f"new {name}")
        return time.monotonic(), time.time_ns()


# ----------------------------------------------------------------------------- the parts


def sample_messages(system: System) -> dict[str, bytes]:
    """A real payload of every key the system uses, by key."""
    found: dict[str, bytes] = {}
    subscriber = system.session.declare_subscriber(
        f"depthpose/{CAMERA_ID}/**", lambda s: found.__setitem__(str(s.key_expr), s.payload.to_bytes())
    )
    try:
        wanted = [bus.frame_key(CAMERA_ID), bus.features_key(CAMERA_ID), bus.hypothesis_key(CAMERA_ID)]
        wanted.append(bus.pose_key(CAMERA_ID))
        wait_for(
            lambda: (
                all(k in found for k in wanted)
                and {k.split("/")[3] for k in found if "/metrics/" in k} >= set(PIPELINE)
            ),
            30.0,
            "message on every key",
        )
    finally:
        subscriber.undeclare()
    for reply in system.session.get(bus.background_key(CAMERA_ID), timeout=2.0):
        if reply.ok is not None:
            found[bus.background_key(CAMERA_ID)] = reply.ok.payload.to_bytes()
    return dict(sorted(found.items()))


def _rejections(metrics: dict[str, MetricsMessage]) -> dict[str, dict[str, int]]:
    return {name: dict(m.rejected) for name, m in metrics.items()}


def _gateway_rejected(system: System) -> dict[str, int]:
    status, body = system.http("/api/v1/metrics")
    return dict(body["gateway"]["rejected"]) if status == 200 and body else {}


def _difference(after: dict[str, int], before: dict[str, int]) -> dict[str, int]:
    return {k: v - before.get(k, 0) for k, v in after.items() if v - before.get(k, 0)}


def run_hostile(system: System, valid: dict[str, bytes], args: argparse.Namespace, advance) -> dict:
    from depthpose.bench.faults import hostile_payloads

    rejected = _rejections(system.metrics())
    gateway = _gateway_rejected(system)
    fps_before = system.pose_rate(args.measure)
    pids, restarts = system.supervisor.pids(), system.supervisor.restarts
    memory = system.memory()
    streams = [
        (key, hostile_payloads(payload, args.messages, seed=args.seed + i))
        for i, (key, payload) in enumerate(valid.items())
    ]
    start, start_ns = time.monotonic(), time.time_ns()
    sent = 0
    for _ in range(args.messages):
        for key, payloads in streams:
            _, payload = next(payloads)
            system.session.put(key, payload)
            sent += 1
        ahead = start + sent / args.rate - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)  # the sending rate
        advance(len(streams))
    seconds = time.monotonic() - start
    fps_during = system.pose_rate(max(seconds, args.measure), since_ns=start_ns)
    time.sleep(2.0)  # the last messages handled
    fps_after = system.pose_rate(args.measure)
    after_metrics = system.metrics()
    after_memory = system.memory()
    by_service = {
        name: _difference(m.rejected, rejected.get(name, {})) for name, m in after_metrics.items() if name in PIPELINE
    }
    by_service["gateway"] = _difference(_gateway_rejected(system), gateway)
    reasons: dict[str, int] = {}
    for counts in by_service.values():
        for reason, n in counts.items():
            reasons[reason] = reasons.get(reason, 0) + n
    return {
        "keys": list(valid),
        "messages_per_key": args.messages,
        "messages": sent,
        "seconds": seconds,
        "rate": sent / seconds,
        "processes_before": sum(p is not None for p in pids.values()),
        "processes_after": sum(p is not None for p in system.supervisor.pids().values()),
        "same_pids": system.supervisor.pids() == pids,
        "restarts": sum(system.supervisor.restarts.values()) - sum(restarts.values()),
        "pose_fps_before": fps_before,
        "pose_fps_during": fps_during,
        "pose_fps_after": fps_after,
        "pose_fps_ratio": fps_during / fps_before if fps_before else 0.0,
        "memory": {
            name: {
                "rss_before_mb": mb,
                "rss_after_mb": after_memory.get(name, 0.0),
                "rss_growth_mb": after_memory.get(name, 0.0) - mb,
            }
            for name, mb in sorted(memory.items())
        },
        "rejected": {name: sum(counts.values()) for name, counts in by_service.items()},
        "rejected_by_service": by_service,
        "rejected_by_reason": reasons,
    }


def run_kill(system: System, name: str) -> dict:
    """SIGKILL ``name``; when it runs again and when poses are back."""
    old = system.pid(name)
    seq = system.serves_pose() or -1
    start = time.monotonic()
    os.kill(old, signal.SIGKILL)
    restarted, spawned_ns = system.restarted(name, old)
    if name == "gateway":
        wait_for(lambda: system.serves_pose(seq), RECOVERY_TIMEOUT_S, "pose from the gateway", poll_s=0.02)
        back, means = time.monotonic(), "the gateway serves a newer pose over HTTP"
    else:
        back = wait_for(
            lambda: system.poses.first_after(spawned_ns, received_after=start), RECOVERY_TIMEOUT_S, "poses", poll_s=0.01
        )
        means = "a full pose of a frame captured after the restart"
    return {"service": name, "restarted_s": restarted - start, "back_s": back - start, "back_means": means}


def run_router_restart(system: System) -> dict:
    old = system.pid("router")
    start = time.monotonic()
    os.kill(old, signal.SIGTERM)
    restarted, spawned_ns = system.restarted("router", old)
    back = wait_for(
        lambda: system.poses.first_after(spawned_ns, received_after=start), RECOVERY_TIMEOUT_S, "poses", poll_s=0.01
    )
    return {
        "restarted_s": restarted - start,
        "back_s": back - start,
        "back_means": "a full pose, at this client, of a frame captured after the new router started",
    }


def run_stall(system: System) -> dict:
    """Stall the source; when ``/health`` says so, when capture is restarted, when poses are back."""
    old = system.pid("capture")
    start = time.monotonic()
    system.stall_file.touch()
    try:
        wait_for(lambda: system.http("/health")[0] == 503, RECOVERY_TIMEOUT_S, "503 from /health", poll_s=0.05)
        unhealthy = time.monotonic()
        wait_for(lambda: system.supervisor.pids()["capture"] != old, RECOVERY_TIMEOUT_S, "capture exit", poll_s=0.01)
    finally:
        system.stall_file.unlink(missing_ok=True)
    restarted, spawned_ns = system.restarted("capture", old)
    back = wait_for(
        lambda: system.poses.first_after(spawned_ns, received_after=start), RECOVERY_TIMEOUT_S, "poses", poll_s=0.01
    )
    return {
        "health_503_s": unhealthy - start,
        "restarted_s": restarted - start,
        "back_s": back - start,
        "back_means": "a full pose of a frame captured after the restart",
    }


def run_cameras(system: System, valid: dict[str, bytes], n: int, advance) -> dict:
    """A pose, a frame and a metrics message on each of ``n`` new camera ids, to the gateway."""
    pose = decode(valid[bus.pose_key(CAMERA_ID)], PoseMessage)
    frame = decode(valid[bus.frame_key(CAMERA_ID)], FrameMessage)
    metrics_key = next(k for k in valid if k.split("/")[2:4] == ["metrics", "features"])
    metrics = decode(valid[metrics_key], MetricsMessage)
    before = system.memory()["gateway"]
    for k in range(n):
        camera = f"intruder{k}"
        instance = bus.instance_id(camera, pid=k)
        system.session.put(bus.pose_key(camera), encode(dataclasses.replace(pose, camera=camera)))
        system.session.put(bus.frame_key(camera), encode(dataclasses.replace(frame, camera=camera)))
        system.session.put(
            bus.metrics_key(camera, "features", instance),
            encode(dataclasses.replace(metrics, camera=camera, instance=instance)),
        )
        if k % 100 == 99:
            advance(100)
    advance(n % 100)
    time.sleep(2.0)  # the last messages handled
    after = system.memory()["gateway"]
    seq = system.serves_pose()
    served = seq is not None and bool(wait_for(lambda: system.serves_pose(seq), 10.0, "newer pose from the gateway"))
    status, body = system.http("/api/v1/metrics")
    listed = system.http("/api/v1/cameras")[1]
    return {
        "cameras": n,
        "rss_before_mb": before,
        "rss_after_mb": after,
        "rss_growth_mb": after - before,
        "real_camera_served": served,
        "cameras_forgotten": body["gateway"]["cameras_forgotten"] if status == 200 and body else None,
        "cameras_listed": len(listed["cameras"]) if listed else None,
    }


def _kill_part(system: System, name: str, advance: Callable[[int], object]) -> dict:
    return run_kill(system, name)


def targets_met(results: dict) -> dict[str, bool]:
    """Whether each part met its target (:data:`depthpose.bench.faults.TARGETS`); a part that did
    not run (the run stopped before it) is not met."""
    checks: dict[str, Callable[[Any], bool]] = {
        "hostile": lambda h: (
            h["same_pids"]
            and h["restarts"] == 0
            and h["pose_fps_ratio"] >= 0.95
            and all(m["rss_growth_mb"] < 20.0 for m in h["memory"].values())
        ),
        "kills": lambda kills: all(k["back_s"] <= 1.5 for k in kills),
        "router": lambda r: r["back_s"] <= 3.0,
        "stall": lambda s: s["health_503_s"] <= 3.0 and s["restarted_s"] <= 10.0,
        "cameras": lambda c: c["rss_growth_mb"] < 50.0 and c["real_camera_served"],
    }
    return {
        "kill" if part == "kills" else part: part in results and check(results[part]) for part, check in checks.items()
    }


# ----------------------------------------------------------------------------- the command


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from depthpose.bench.faults import TARGETS, markdown

    prepare_output_dir(args.out)
    if args.db is not None and not args.db.is_file():
        raise CommandError(f"no pose database at {args.db}")
    log_dir = Path(tempfile.mkdtemp(prefix="depthpose-bench-faults-"))
    t0 = time.perf_counter()
    with System(args, log_dir) as system:
        print(
            f"bench faults: router {system.endpoint}, gateway port {system.gateway_port}, service logs in {log_dir}",
            flush=True,
        )
        wait_for(lambda: system.poses.first_after(0), FIRST_POSE_TIMEOUT_S, "first pose", poll_s=0.1)
        time.sleep(args.warmup)  # kernels loaded, caches and buffers filled: left out
        valid = sample_messages(system)
        total = args.messages * len(valid) + len(args.kill) + 2 + args.cameras
        results: dict = {
            "camera": args.camera,
            "motion": args.motion,
            "standby": args.standby,
            "log_dir": str(log_dir),
        }
        parts: list[tuple[str, str, Callable[[Callable[[int], object]], dict]]] = [
            ("hostile messages", "hostile", lambda advance: run_hostile(system, valid, args, advance))
        ]
        parts += [(f"SIGKILL {name}", "kills", functools.partial(_kill_part, system, name)) for name in args.kill]
        parts += [
            ("router restart", "router", lambda _: run_router_restart(system)),
            ("stalled source", "stall", lambda _: run_stall(system)),
            ("camera ids", "cameras", lambda advance: run_cameras(system, valid, args.cameras, advance)),
        ]
        with tqdm(total=total, desc="bench faults", unit="step", disable=None) as bar:
            for label, key, work in parts:
                bar.set_postfix_str(label, refresh=False)
                try:
                    if key != "hostile":
                        system.wait_steady()  # the system recovered from the part before
                    result = work(bar.update)
                except CommandError as exc:  # it did not recover: the rest would measure nothing
                    results["stopped"] = {"part": label, "reason": str(exc)}
                    tqdm.write(f"bench faults: stopped at {label}: {exc}")
                    break
                if key == "kills":
                    results.setdefault("kills", []).append(result)
                    bar.update(1)
                else:
                    results[key] = result
                    bar.update(1 if key in ("router", "stall") else 0)
        results["restarts"] = system.supervisor.restarts
    results["targets"] = TARGETS
    results["targets_met"] = targets_met(results)
    elapsed = time.perf_counter() - t0
    machine = machine_info()
    command = (
        f"depthpose bench faults --messages {args.messages} --rate {args.rate:g} --kill {' '.join(args.kill)} "
        f"--cameras {args.cameras} --out {args.out}"
        + (f" --db {args.db}" if args.db else "")
        + ("" if args.standby else " --no-standby")
    )
    header = (
        f"`{command}`, {machine['date']}, {elapsed / 60:.1f} min; {machine['cpu']} ({machine['cpu_count']} cores, "
        f"load average {machine['load_average'][0]:.1f} after the run), depthpose {machine['depthpose']}."
    )
    write_results(
        args.out,
        "results",
        {
            "benchmark": "faults",
            "command": command,
            "seconds": round(elapsed, 1),
            "machine": machine,
            "results": results,
        },
        markdown(results, header=header),
    )
    _print_summary(results)
    print(f"{elapsed:.0f} s; wrote {args.out / 'results.json'}, results.md")
    return 1 if "stopped" in results else 0


def _print_summary(results: dict) -> None:
    rows = []
    if "hostile" in results:
        h = results["hostile"]
        rows.append(
            (
                f"hostile: {h['messages']} messages",
                f"{h['processes_after']}/{h['processes_before']} processes, {h['restarts']} restarts, poses/s "
                f"{h['pose_fps_during']:.1f}/{h['pose_fps_before']:.1f}, RSS growth max "
                f"{max(m['rss_growth_mb'] for m in h['memory'].values()):+.1f} MB, "
                f"{sum(h['rejected'].values())} rejected",
                results["targets_met"]["hostile"],
            )
        )
    for k in results.get("kills", []):
        rows.append(
            (
                f"SIGKILL {k['service']}",
                f"restarted {k['restarted_s']:.2f} s, back {k['back_s']:.2f} s",
                k["back_s"] <= 1.5,
            )
        )
    if "router" in results:
        rows.append(("router restart", f"back {results['router']['back_s']:.2f} s", results["targets_met"]["router"]))
    if "stall" in results:
        st = results["stall"]
        rows.append(
            (
                "stalled source",
                f"503 after {st['health_503_s']:.2f} s, restarted {st['restarted_s']:.2f} s, back {st['back_s']:.2f} s",
                results["targets_met"]["stall"],
            )
        )
    if "cameras" in results:
        c = results["cameras"]
        rows.append(
            (
                f"{c['cameras']} camera ids",
                f"gateway RSS {c['rss_growth_mb']:+.1f} MB, real camera served: {c['real_camera_served']}",
                results["targets_met"]["cameras"],
            )
        )
    if "stopped" in results:
        rows.append((f"stopped at {results['stopped']['part']}", results["stopped"]["reason"], False))
    print_table(
        [{"part": part, "figure": figure, "met": "yes" if met else "NO"} for part, figure, met in rows],
        [("part", "part", "s"), ("figure", "measured", "s"), ("met", "target met", "s")],
    )
