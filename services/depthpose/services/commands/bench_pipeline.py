"""``depthpose bench pipeline``: the services as processes over zenoh, end to end.

Starts what ``depthpose up`` starts (a router on a free loopback port, features, lookup,
fusion, and capture simulating a clip), connects as a client and measures three phases:

- **paced**: capture at ``--fps`` (default 30) for ``--seconds``: capture-to-pose latency
  (p50, p99, max; as fusion stamps it, and as this client receives it), delivered poses
  per second, and whether latency grows over the phase (a backlog would make it);
- **free-running**: capture at ``--max-input-fps`` (default 120), faster than the pipeline
  can go, for ``--max-seconds``: the poses per second it delivers at most, the stages
  dropping the stale frames;
- **frame by frame**: capture's ``max`` pace (the next frame when the previous pose is
  back) for ``--max-seconds``: the rate with every frame processed.

Per phase the drops per stage come from the services' metrics (counter differences over
the phase): frames features had no time for, features lookup and fusion skipped, frames
fusion went on without a database hypothesis.  The first ``--warmup`` seconds of each
phase are left out (kernels loading, the first stream's start).

``--people 2`` streams a simulated recording of two people side by side (other meshes than
the tracking model's, each with their own motion, both in place) instead of one: a pose message per tracked
person per frame, so poses per second are twice the frames.  ``--cameras N`` runs N cameras at
once, each with its own pipeline as ``depthpose up --camera-id`` repeated starts them, and
measures the paced phase only, per camera; the drops are also given per third of the phase,
so that drops growing over a long run (``--seconds 300``) show.
"""

from __future__ import annotations

import argparse
import socket
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from depthpose import bus
from depthpose.cli import CommandError, add_data_option, add_database_option, positive_float, positive_int
from depthpose.commands.bench import add_output_option, prepare_output_dir, print_table, write_report
from depthpose.messages import MessageError, PoseMessage, decode
from depthpose.services.commands.up import add_standby_option, up_specs

#: Counters that are drops, per service: (counter, label in the report).
DROP_COUNTERS: dict[str, tuple[tuple[str, str], ...]] = {
    "capture": (("late", "capture_late"),),
    "features": (("frame_dropped", "features_frames_dropped"),),
    "lookup": (("features_dropped", "lookup_features_dropped"),),
    "fusion": (
        ("features_dropped", "fusion_features_dropped"),
        ("local_only", "fusion_local_only"),
        ("hypothesis_stale", "fusion_hypotheses_unused"),
    ),
}
#: How long to wait for the first pose of a phase (seconds): capture renders its clip first.
FIRST_POSE_TIMEOUT_S = 180.0


def add_simulated_clip_options(parser: argparse.ArgumentParser, *, clip_seconds: float) -> None:
    """``--camera``, ``--motion`` and ``--clip-seconds``: what the system benchmarks' capture
    simulates and loops."""
    parser.add_argument(
        "--camera", default="sr4000", choices=("sr4000", "kinect-half"), help="simulated camera (default sr4000)"
    )
    parser.add_argument("--motion", default="02_05", metavar="CLIP", help="clip to simulate (default 02_05)")
    parser.add_argument(
        "--clip-seconds",
        type=positive_float,
        default=clip_seconds,
        metavar="S",
        help=f"simulate the clip's first S seconds, looped (default {clip_seconds:g})",
    )


def register(benchmarks: argparse._SubParsersAction) -> None:
    parser = benchmarks.add_parser(
        "pipeline",
        help="the services end to end: latency and fps at 30 fps, maximum fps, drops per stage",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_simulated_clip_options(parser, clip_seconds=10.0)
    parser.add_argument("--fps", type=positive_float, default=30.0, help="paced input rate (default 30)")
    parser.add_argument("--seconds", type=positive_float, default=30.0, help="paced phase (default 30 s)")
    parser.add_argument(
        "--max-input-fps", type=positive_float, default=120.0, help="input rate of the free-running phase (default 120)"
    )
    parser.add_argument(
        "--max-seconds",
        type=positive_float,
        default=15.0,
        help="free-running and frame-by-frame phases, each (default 15 s)",
    )
    parser.add_argument(
        "--warmup", type=float, default=3.0, metavar="S", help="left out at the start of each phase (default 3 s)"
    )
    parser.add_argument(
        "--people", type=int, choices=(1, 2), default=1, help="people in view: 1 (default) or 2 side by side"
    )
    parser.add_argument(
        "--cameras", type=positive_int, default=1, metavar="N", help="cameras at once, a pipeline each (default 1)"
    )
    add_standby_option(parser)
    add_database_option(parser)
    add_data_option(parser)
    add_output_option(parser)
    parser.set_defaults(func=run)


class PoseLog:
    """(seq, capture ns, fusion latency ms, received ns, local-only, person) of each pose, per camera."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._rows: dict[str, list[tuple[int, int, float, int, bool, int]]] = {}
        self.first = threading.Event()

    def add(self, payload: bytes) -> None:
        received = time.time_ns()
        try:
            pose = decode(payload, PoseMessage)
        except MessageError:
            return
        row = (pose.seq, pose.t_capture_ns, pose.latency_ms, received, pose.local_only, pose.person)
        with self._lock:
            self._rows.setdefault(pose.camera, []).append(row)
        self.first.set()

    def take(self, camera: str) -> np.ndarray:
        """The rows of ``camera`` since the last call, as a (n, 6) float64 array."""
        with self._lock:
            rows = self._rows.pop(camera, [])
        return np.array(rows, dtype=np.float64).reshape(-1, 6)

    def clear(self) -> None:
        with self._lock:
            self._rows.clear()


def latency_summary(rows: np.ndarray, seconds: float) -> dict:
    """Figures of one phase of one camera from :class:`PoseLog` rows over ``seconds``."""
    if len(rows) == 0:
        return {"poses": 0, "delivered_fps": 0.0, "frames_fps": 0.0}
    fusion_ms = rows[:, 2]
    client_ms = (rows[:, 3] - rows[:, 1]) / 1e6
    thirds = np.array_split(fusion_ms, 3)
    return {
        "poses": int(len(rows)),
        "delivered_fps": len(rows) / seconds,
        "frames_fps": len(np.unique(rows[:, 0])) / seconds,
        "people_per_frame": len(rows) / len(np.unique(rows[:, 0])),
        "latency_p50_ms": float(np.percentile(fusion_ms, 50)),
        "latency_p99_ms": float(np.percentile(fusion_ms, 99)),
        "latency_max_ms": float(fusion_ms.max()),
        "client_latency_p50_ms": float(np.percentile(client_ms, 50)),
        "client_latency_p99_ms": float(np.percentile(client_ms, 99)),
        # A backlog shows as latency growing through the phase.
        "latency_p50_first_third_ms": float(np.median(thirds[0])),
        "latency_p50_last_third_ms": float(np.median(thirds[-1])),
        "latency_p99_last_third_ms": float(np.percentile(thirds[-1], 99)),
        "local_only": int(rows[:, 4].sum()),
    }


def _counters(session, camera: str) -> dict[str, dict[str, int]]:
    return {m.service: m.counters for m in bus.query_metrics(session, camera)}


def stage_drops(before: dict, after: dict) -> dict[str, int]:
    """The drop counters of :data:`DROP_COUNTERS` over a phase: ``after - before`` per service."""
    drops = {}
    for service, counters in DROP_COUNTERS.items():
        for counter, label in counters:
            drops[label] = after.get(service, {}).get(counter, 0) - before.get(service, {}).get(counter, 0)
    return drops


def _measure(session, log: PoseLog, cameras: list[str], *, warmup: float, seconds: float) -> dict[str, dict]:
    """Each camera's figures over ``seconds`` after ``warmup``: latency, rates, drops (whole and per third)."""
    if not log.first.wait(FIRST_POSE_TIMEOUT_S):
        raise CommandError(f"no pose within {FIRST_POSE_TIMEOUT_S:.0f} s of starting capture")
    time.sleep(warmup)  # the warm-up interval, left out
    counts = [{c: _counters(session, c) for c in cameras}]
    log.clear()
    start = time.monotonic()
    for _ in range(3):  # the measured interval, in thirds
        time.sleep(seconds / 3)
        counts.append({c: _counters(session, c) for c in cameras})
    elapsed = time.monotonic() - start
    results = {}
    for camera in cameras:
        before, after = counts[0][camera], counts[-1][camera]
        published = after.get("capture", {}).get("published", 0) - before.get("capture", {}).get("published", 0)
        thirds = [stage_drops(a[camera], b[camera]) for a, b in zip(counts, counts[1:])]
        results[camera] = {
            **latency_summary(log.take(camera), elapsed),
            "seconds": elapsed,
            "frames_published": published,
            "input_fps": published / elapsed,
            **stage_drops(before, after),
            "drops_per_third": [sum(t.values()) - t["fusion_hypotheses_unused"] for t in thirds],
        }
    return results


def two_people_recording(args: argparse.Namespace, out: Path) -> Path:
    """A recording of two people side by side 0.9 m apart, 3 m from the camera (female1605 with
    ``--motion`` to the camera's left, the base mesh with 02_10 to its right: clips that stay in
    place, so that the loop does not make a person jump and come back as someone new), for
    ``--clip-seconds``; where ``bench pipeline --people 2`` streams from."""
    from depthpose.body import load_body_model
    from depthpose.camera import camera_preset
    from depthpose.motion.files import load_motion
    from depthpose.sim.sensor import sensor_preset
    from depthpose.sim.simulate import Performer, Placement, simulate_actors

    performers = []
    for mesh, clip, lateral in (("female1605", args.motion, 0.45), ("base", "02_10", -0.45)):
        body = load_body_model(args.data, mesh)
        motion = load_motion(clip, body.rest_joints, data_dir=args.data, fps=30).slice_time(0.0, args.clip_seconds)
        performers.append(Performer(body, motion, Placement(3.0, lateral_m=lateral, turn_deg=0.0)))
    seconds = min(p.motion.n_frames for p in performers) / 30.0  # the same frames for both
    performers = [Performer(p.body, p.motion.slice_time(0.0, seconds), p.placement) for p in performers]
    recording = simulate_actors(performers, camera_preset(args.camera), sensor_preset(args.camera), seed=5)
    return recording.save(out / "two-people.npz")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(args: argparse.Namespace) -> int:
    from depthpose.services.supervisor import ServiceSpec, Supervisor, depthpose_argv

    prepare_output_dir(args.out)
    if args.db is not None and not args.db.is_file():
        raise CommandError(f"no pose database at {args.db}")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cameras = ["bench"] if args.cameras == 1 else [f"bench{k}" for k in range(args.cameras)]
    log_dir = Path(tempfile.mkdtemp(prefix="depthpose-bench-pipeline-"))
    if args.people == 2:
        print(f"bench pipeline: simulating two people for {args.clip_seconds:g} s ...", flush=True)
        source = ["--recording", str(two_people_recording(args, log_dir))]
    else:
        source = ["--motion", args.motion, "--camera", args.camera, "--seconds", str(args.clip_seconds)]
    paced = ["--fps", str(args.fps), "--pace", "realtime"]
    specs = up_specs(
        endpoint=endpoint,
        camera_id=cameras,
        capture_args=[*source, *paced],
        db=args.db,
        data_dir=args.data,
        standby=args.standby,
        features_args=["--max-people", str(args.people)],
    )
    later = {
        "free_running": ["--fps", str(args.max_input_fps), "--pace", "realtime"],
        "frame_by_frame": ["--fps", str(args.fps), "--pace", "max"],
    }
    people = "two people" if args.people == 2 else f"{args.motion} simulated"
    print(
        f"bench pipeline: {len(cameras)} camera(s), {args.camera}, {people}, router {endpoint}, "
        f"service logs in {log_dir}",
        flush=True,
    )
    results: dict = {
        "camera": args.camera,
        "motion": args.motion,
        "people": args.people,
        "cameras": args.cameras,
        "fps": args.fps,
        "max_input_fps": args.max_input_fps,
        "warmup_s": args.warmup,
        "standby": args.standby,
        "log_dir": str(log_dir),
    }
    with (
        Supervisor(specs, log_dir=log_dir) as supervisor,
        bus.open_session(bus.BusSettings(connect=(endpoint,))) as session,
    ):
        stop = threading.Event()
        watcher = threading.Thread(target=supervisor.run, args=(stop.is_set,), daemon=True)
        watcher.start()
        log = PoseLog()
        subscriber = session.declare_subscriber(bus.pose_key("*"), lambda s: log.add(s.payload.to_bytes()))
        try:
            results["paced"] = _measure(session, log, cameras, warmup=args.warmup, seconds=args.seconds)
            running = "capture"
            for phase, pace in later.items() if len(cameras) == 1 else ():
                supervisor.remove(running)
                log.clear()
                log.first.clear()
                running = f"capture-{phase}"
                argv = depthpose_argv(
                    "service",
                    "capture",
                    "--connect",
                    endpoint,
                    "--camera-id",
                    cameras[0],
                    *source,
                    *pace,
                    "--wait-for",
                    "features",
                    "fusion",
                    data_dir=args.data,
                )
                supervisor.add(ServiceSpec(running, argv))
                results[phase] = _measure(session, log, cameras, warmup=args.warmup, seconds=args.max_seconds)
            results["rss_mb"] = supervisor_rss_mb(supervisor)
            results["restarts"] = supervisor.restarts
        finally:
            subscriber.undeclare()
            stop.set()
            watcher.join()
    phases = {"paced": f"paced {args.fps:g} fps"}
    if len(cameras) == 1:
        phases |= {"free_running": f"free-running {args.max_input_fps:g} fps", "frame_by_frame": "frame by frame"}
    path = write_report(args.out, "pipeline", results)
    rows = [
        {"phase": label, "cam": camera, **figures, "thirds": " / ".join(map(str, figures["drops_per_third"]))}
        for phase, label in phases.items()
        for camera, figures in results[phase].items()
    ]
    print_table(
        rows,
        [
            ("phase", "phase", "s"),
            ("cam", "camera", "s"),
            ("input_fps", "input fps", ".1f"),
            ("frames_fps", "frames/s", ".1f"),
            ("delivered_fps", "poses/s", ".1f"),
            ("latency_p50_ms", "p50 ms", ".1f"),
            ("latency_p99_ms", "p99 ms", ".1f"),
            ("latency_max_ms", "max ms", ".1f"),
            ("client_latency_p99_ms", "client p99", ".1f"),
            ("latency_p50_last_third_ms", "p50 last 1/3", ".1f"),
            ("features_frames_dropped", "feat drop", "d"),
            ("lookup_features_dropped", "lookup drop", "d"),
            ("fusion_features_dropped", "fusion drop", "d"),
            ("fusion_local_only", "local-only", "d"),
            ("thirds", "drops by third", "s"),
        ],
    )
    print(f"memory of the processes: {results['rss_mb']:.0f} MB (RSS, summed)")
    print(f"wrote {path}")
    return 0


def rss_mb(pid: int) -> float | None:
    """The resident memory of a process (MB), or None when it is gone."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def supervisor_rss_mb(supervisor) -> float:
    """The resident memory of every process the supervisor runs (standbys too), MB."""
    pids = [*supervisor.pids().values(), *supervisor.standby_pids().values()]
    return sum(mb for pid in pids if pid is not None and (mb := rss_mb(pid)) is not None)
