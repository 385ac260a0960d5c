"""``depthpose watch``: print the poses arriving over Zenoh, once a second per camera (a client)."""

from __future__ import annotations

import argparse
import collections
import math
import threading
import time
from pathlib import Path

import numpy as np

from depthpose import bus
from depthpose.cli import CommandError, StopFlag, check_output, positive_float
from depthpose.messages import MessageError, PoseMessage, decode
from depthpose.takes import TakeRecorder, add_per_frame_bones_option, take_paths, write_bvh


def register(subparsers: argparse._SubParsersAction) -> None:
    _register_watch(subparsers)


def _register_watch(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "watch",
        help="print the poses arriving, once a second per camera",
        description="Connect to the zenoh network as a client and print per camera and second: poses "
        "received, capture-to-pose latency, person found, winners, local-only share; "
        "and the live service instances at the start.",
    )
    parser.add_argument(
        "--connect",
        nargs="+",
        default=[bus.DEFAULT_ENDPOINT],
        metavar="ENDPOINT",
        help=f"router endpoint(s) (default {bus.DEFAULT_ENDPOINT})",
    )
    bus.add_connect_timeout_option(parser)
    parser.add_argument("--camera-id", default="*", metavar="ID", help="one camera (default: all)")
    parser.add_argument("--seconds", type=positive_float, default=None, help="stop after S seconds")
    parser.add_argument(
        "--bvh",
        type=Path,
        metavar="TAKE.bvh",
        help="also record the poses as a BVH take, written when watch ends (--seconds or Ctrl-C); one "
        "file per person: TAKE.bvh for one, TAKE-<camera>.bvh and TAKE-<camera>-<person id>.bvh for several "
        "(a camera's first person is named by the camera; docs/gateway.md)",
    )
    add_per_frame_bones_option(parser, "--bvh-per-frame-bones")
    parser.set_defaults(func=run_watch)


class PoseStats:
    """Poses per camera since the last :meth:`take` (fed from a zenoh callback)."""

    def __init__(self, recorder: TakeRecorder | None = None) -> None:
        self._lock = threading.Lock()
        self._poses: dict[str, list[PoseMessage]] = collections.defaultdict(list)
        self.rejected = 0
        self.recorder = recorder  # also fed every valid pose (under the lock)

    def add(self, payload: bytes) -> None:
        try:
            pose = decode(payload, PoseMessage)
        except MessageError:
            with self._lock:
                self.rejected += 1
            return
        with self._lock:
            self._poses[pose.camera].append(pose)
            if self.recorder is not None:
                self.recorder.add(pose)

    def take(self) -> dict[str, list[PoseMessage]]:
        with self._lock:
            poses, self._poses = self._poses, collections.defaultdict(list)
        return poses


def summary_line(camera: str, poses: list[PoseMessage], seconds: float) -> str:
    """One ``watch`` line for a camera's poses over ``seconds``."""
    latency = np.array([p.latency_ms for p in poses])
    winners = collections.Counter(p.winner for p in poses)
    person = sum(p.has_person for p in poses)
    local_only = sum(p.local_only for p in poses)
    frames = len({(p.stream, p.seq) for p in poses})
    text = f"{camera}: {len(poses) / seconds:5.1f} poses/s"
    if poses:
        newest = poses[-1].people
        tracked = sum(p.state == "tracked" for p in newest)
        text += f" ({frames / seconds:.1f} frames/s, people: {tracked} tracked, {len(newest) - tracked} more in view)"
        text += (
            f", latency p50 {np.percentile(latency, 50):5.1f} ms p99 {np.percentile(latency, 99):5.1f} ms"
            f", person {100 * person / len(poses):3.0f}%, winners "
            + " ".join(f"{w} {100 * n / len(poses):.0f}%" for w, n in sorted(winners.items()))
            + f", local-only {100 * local_only / len(poses):.0f}%"
        )
        notes = {p.note for p in poses if p.note}
        if notes:
            text += f" ({'; '.join(sorted(notes))[:120]})"
    return text


def run_watch(args: argparse.Namespace) -> int:
    if args.bvh is not None:
        check_output(args.bvh, flag="--bvh")
    try:
        settings = bus.BusSettings(mode="client", connect=tuple(args.connect), connect_timeout_s=args.connect_timeout)
        key = bus.pose_key(args.camera_id)
        session = bus.open_session(settings)
    except (ValueError, bus.NoRouterError) as exc:
        raise CommandError(str(exc)) from None
    # Signals only set the flag from here on: until the session is open they end the process.
    stop = StopFlag()
    stats = PoseStats(TakeRecorder() if args.bvh is not None else None)
    end = math.inf if args.seconds is None else time.monotonic() + args.seconds
    with session:
        alive = bus.alive_instances(session)
        print("live: " + (", ".join(f"{s} {i}" for s, i in sorted(alive)) or "no depthpose service"), flush=True)
        subscriber = session.declare_subscriber(key, lambda sample: stats.add(sample.payload.to_bytes()))
        last = time.monotonic()
        while not stop() and time.monotonic() < end:
            time.sleep(min(1.0, max(0.0, end - time.monotonic())))  # the reporting interval
            now = time.monotonic()
            for camera, poses in sorted(stats.take().items()):
                print(summary_line(camera, poses, now - last), flush=True)
            last = now
        subscriber.undeclare()
    if stats.rejected:
        print(f"rejected {stats.rejected} pose messages that did not validate")
    if stats.recorder is not None:
        write_takes(stats.recorder, args.bvh, per_frame_bones=args.per_frame_bones)
    return 0


def write_takes(recorder: TakeRecorder, out: Path, *, per_frame_bones: bool = False) -> None:
    """Write each person's take of ``recorder`` (:func:`depthpose.takes.take_paths`) and say so."""
    takes = recorder.takes()
    if not takes:
        seen = ", ".join(recorder.persons) or "none"
        raise CommandError(f"--bvh {out}: no pose with a person arrived (cameras seen: {seen}); nothing written")
    for person, path in take_paths(out, [t.person for t in takes]).items():
        take = next(t for t in takes if t.person == person)
        try:
            write_bvh(take, path, per_frame_bones=per_frame_bones)
        except OSError as exc:
            raise CommandError(f"cannot write {path}: {exc.strerror or exc}") from None
        held = f", {take.held} without the person held" if take.held else ""
        print(f"wrote {path}: {person}, {len(take.frames)} frames at {take.fps:.3g} fps{held}", flush=True)
