"""``depthpose bench soak``: the whole system at 30 fps for minutes; memory, drops and rate over time.

Starts what ``depthpose up`` starts (router, features, lookup, fusion, gateway, and capture
simulating a looped clip at ``--fps``, paced in real time) on free loopback ports, connects as
a client, and every ``--sample`` seconds records per service its resident memory (VmRSS of
its process) and counters, the poses received with their latency, and whether the gateway
serves the latest pose.  The first ``--warmup`` seconds are left out (kernels load, caches
and queues fill).  Per service the report gives the memory at the start and end of the run,
its maximum and its trend (a least-squares line through the samples, MB per minute: flat
memory is a trend near 0); per drop counter the drops per minute in the first and the last
third of the run (drops that grow show there); the poses per second per sample; the
latency; restarts.
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from depthpose import bus
from depthpose.cli import CommandError, add_data_option, add_database_option, positive_float
from depthpose.commands.bench import add_output_option, prepare_output_dir, print_table, write_report
from depthpose.services.commands.bench_pipeline import (
    DROP_COUNTERS,
    FIRST_POSE_TIMEOUT_S,
    PoseLog,
    add_simulated_clip_options,
    free_port,
    latency_summary,
    rss_mb,
)
from depthpose.services.commands.up import up_specs

CAMERA_ID = "soak"


def register(benchmarks: argparse._SubParsersAction) -> None:
    parser = benchmarks.add_parser(
        "soak",
        help="the services for minutes at 30 fps: memory per service, drops, poses per second",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--minutes", type=positive_float, default=10.0, help="measured time (default 10)")
    parser.add_argument("--fps", type=positive_float, default=30.0, help="capture rate (default 30)")
    parser.add_argument(
        "--sample", type=positive_float, default=10.0, metavar="S", help="record every S seconds (default 10)"
    )
    parser.add_argument(
        "--warmup", type=float, default=30.0, metavar="S", help="left out after the first pose (default 30 s)"
    )
    add_simulated_clip_options(parser, clip_seconds=10.0)
    add_database_option(parser)
    add_data_option(parser)
    add_output_option(parser)
    parser.set_defaults(func=run)


# ----------------------------------------------------------------------------- samples


@dataclass
class Sample:
    """What one sampling instant saw (``t_s``: seconds since the warm-up ended)."""

    t_s: float
    rss_mb: dict[str, float]  # service -> resident memory
    counters: dict[str, dict[str, int]]  # service -> its counters
    poses: int  # poses received since the sample before
    interval_s: float
    gateway_ok: bool


def memory_summary(samples: list[Sample]) -> dict[str, dict[str, float]]:
    """Per service: start, end and maximum memory (MB) and its trend (MB per minute)."""
    summary = {}
    services = sorted({s for sample in samples for s in sample.rss_mb})
    for service in services:
        points = np.array([(x.t_s, x.rss_mb[service]) for x in samples if service in x.rss_mb])
        trend = float(np.polyfit(points[:, 0] / 60.0, points[:, 1], 1)[0]) if len(points) >= 2 else float("nan")
        summary[service] = {
            "rss_start_mb": float(points[0, 1]),
            "rss_end_mb": float(points[-1, 1]),
            "rss_max_mb": float(points[:, 1].max()),
            "rss_trend_mb_per_min": trend,
        }
    return summary


def drop_summary(samples: list[Sample]) -> dict[str, dict[str, float]]:
    """Per drop counter of :data:`DROP_COUNTERS`: the total over the run and the drops per
    minute in its first and last third (from counter differences between samples)."""
    times = np.array([s.t_s for s in samples])
    thirds = np.array_split(np.arange(len(samples)), 3)
    summary = {}
    for service, counters in DROP_COUNTERS.items():
        for counter, label in counters:
            values = np.array([s.counters.get(service, {}).get(counter, 0) for s in samples], dtype=np.float64)
            rates = []
            for part in (thirds[0], thirds[-1]):
                first, last = part[0], part[-1]
                start = max(first - 1, 0)  # the third's counts since the sample before it
                minutes = (times[last] - times[start]) / 60.0
                rates.append(float((values[last] - values[start]) / minutes) if minutes > 0 else 0.0)
            summary[label] = {
                "total": float(values[-1] - values[0]),
                "first_third_per_min": rates[0],
                "last_third_per_min": rates[1],
            }
    return summary


def rate_summary(samples: list[Sample]) -> dict[str, float]:
    """Poses per second over the sampling intervals: mean, minimum, maximum."""
    rates = np.array([s.poses / s.interval_s for s in samples if s.interval_s > 0])
    return {"fps_mean": float(rates.mean()), "fps_min": float(rates.min()), "fps_max": float(rates.max())}


# ----------------------------------------------------------------------------- running


def _gateway_ok(port: int) -> bool:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/v1/cameras/{CAMERA_ID}/pose", timeout=5) as r:
            return r.status == 200
    except (urllib.error.URLError, OSError):
        return False


@dataclass
class _Run:
    supervisor: object
    session: object
    log: PoseLog
    gateway_port: int
    samples: list[Sample] = field(default_factory=list)
    rows: list[np.ndarray] = field(default_factory=list)

    def sample(self, t_s: float, interval_s: float) -> Sample:
        rows = self.log.take(CAMERA_ID)
        self.rows.append(rows)
        counters = {m.service: m.counters for m in bus.query_metrics(self.session, CAMERA_ID)}
        memory = {
            name: mb
            for name, pid in self.supervisor.pids().items()
            if pid is not None and (mb := rss_mb(pid)) is not None
        }
        sample = Sample(
            t_s=t_s,
            rss_mb=memory,
            counters=counters,
            poses=len(rows),
            interval_s=interval_s,
            gateway_ok=_gateway_ok(self.gateway_port),
        )
        self.samples.append(sample)
        return sample


def run(args: argparse.Namespace) -> int:
    from depthpose.services.supervisor import Supervisor

    prepare_output_dir(args.out)
    if args.db is not None and not args.db.is_file():
        raise CommandError(f"no pose database at {args.db}")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log_dir = Path(tempfile.mkdtemp(prefix="depthpose-bench-soak-"))
    gateway_port = free_port()
    capture = [
        "--motion",
        args.motion,
        "--camera",
        args.camera,
        "--seconds",
        str(args.clip_seconds),
        "--fps",
        str(args.fps),
        "--pace",
        "realtime",
    ]
    specs = up_specs(
        endpoint=endpoint,
        camera_id=CAMERA_ID,
        capture_args=capture,
        db=args.db,
        data_dir=args.data,
        http_port=gateway_port,
    )
    total_s = args.minutes * 60.0
    print(
        f"bench soak: {args.minutes:g} min at {args.fps:g} fps ({args.camera}, {args.motion}), router "
        f"{endpoint}, gateway port {gateway_port}, service logs in {log_dir}",
        flush=True,
    )
    with (
        Supervisor(specs, log_dir=log_dir) as supervisor,
        bus.open_session(bus.BusSettings(connect=(endpoint,))) as session,
    ):
        stop = threading.Event()
        watcher = threading.Thread(target=supervisor.run, args=(stop.is_set,), daemon=True)
        watcher.start()
        soak = _Run(supervisor, session, PoseLog(), gateway_port)
        subscriber = session.declare_subscriber(bus.pose_key(CAMERA_ID), lambda s: soak.log.add(s.payload.to_bytes()))
        try:
            if not soak.log.first.wait(FIRST_POSE_TIMEOUT_S):
                raise CommandError(f"no pose within {FIRST_POSE_TIMEOUT_S:.0f} s of starting")
            time.sleep(args.warmup)  # the warm-up, left out
            soak.log.take(CAMERA_ID)
            start = last = time.monotonic()
            soak.sample(0.0, 0.0)
            while last - start < total_s:
                time.sleep(max(0.0, min(args.sample, start + total_s - last)))  # the sampling period
                now = time.monotonic()
                sample = soak.sample(now - start, now - last)
                last = now
                print(
                    f"  {sample.t_s / 60:5.1f} min  {sample.poses / sample.interval_s:5.1f} poses/s  "
                    + "  ".join(f"{k} {v:.0f} MB" for k, v in sorted(sample.rss_mb.items())),
                    flush=True,
                )
            restarts = supervisor.restarts
        finally:
            subscriber.undeclare()
            stop.set()
            watcher.join()
    rows = np.concatenate(soak.rows[1:]) if len(soak.rows) > 1 else np.zeros((0, 5))
    samples = soak.samples
    results = {
        "minutes": args.minutes,
        "fps": args.fps,
        "camera": args.camera,
        "motion": args.motion,
        "warmup_s": args.warmup,
        "sample_s": args.sample,
        "log_dir": str(log_dir),
        "memory": memory_summary(samples),
        "drops": drop_summary(samples),
        "rate": rate_summary(samples[1:]),
        "latency": latency_summary(rows, samples[-1].t_s),
        "gateway_ok_share": float(np.mean([s.gateway_ok for s in samples])),
        "restarts": restarts,
        "samples": [vars(s) for s in samples],
    }
    print_table(
        [{"service": k, **v, "restarts": restarts.get(k, 0)} for k, v in results["memory"].items()],
        [
            ("service", "service", "s"),
            ("rss_start_mb", "RSS start MB", ".1f"),
            ("rss_end_mb", "end MB", ".1f"),
            ("rss_max_mb", "max MB", ".1f"),
            ("rss_trend_mb_per_min", "trend MB/min", "+.2f"),
            ("restarts", "restarts", "d"),
        ],
    )
    print()
    print_table(
        [{"drop": k, **v} for k, v in results["drops"].items()],
        [
            ("drop", "drops", "s"),
            ("total", "total", ".0f"),
            ("first_third_per_min", "first 1/3 /min", ".1f"),
            ("last_third_per_min", "last 1/3 /min", ".1f"),
        ],
    )
    rate, latency = results["rate"], results["latency"]
    print(
        f"\nposes/s mean {rate['fps_mean']:.1f} (min {rate['fps_min']:.1f}, max {rate['fps_max']:.1f}); "
        f"latency p50 {latency.get('latency_p50_ms', float('nan')):.1f} ms, "
        f"p99 {latency.get('latency_p99_ms', float('nan')):.1f} ms; "
        f"gateway served the pose in {100 * results['gateway_ok_share']:.0f}% of the samples"
    )
    path = write_report(args.out, "soak", results)
    print(f"wrote {path}")
    return 0
