"""A test's eyes on one host of the multi-host test (run inside its network namespace).

Prints one JSON line per pose received over zenoh (``{"kind": "pose", "seq", "stream",
"t_capture_ns", "t_recv_ns", "local_only", "has_person"}``) and, with ``--gateway URL``,
one per poll of the gateway's latest pose (``{"kind": "gateway", "t_ns", "status", "seq"}``,
every ``--poll`` seconds), until SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
import urllib.error
import urllib.request

from depthpose import bus
from depthpose.messages import MessageError, PoseMessage, decode

_lock = threading.Lock()


def emit(record: dict) -> None:
    with _lock:
        sys.stdout.write(json.dumps(record) + "\n")
        sys.stdout.flush()


def on_pose(sample) -> None:
    received = time.time_ns()
    try:
        pose = decode(sample.payload.to_bytes(), PoseMessage)
    except MessageError:
        emit({"kind": "rejected", "t_recv_ns": received})
        return
    emit(
        {
            "kind": "pose",
            "seq": pose.seq,
            "stream": pose.stream,
            "t_capture_ns": pose.t_capture_ns,
            "t_recv_ns": received,
            "local_only": pose.local_only,
            "has_person": pose.has_person,
        }
    )


def poll_gateway(url: str) -> dict:
    record = {"kind": "gateway", "t_ns": time.time_ns(), "status": None, "seq": None}
    try:
        with urllib.request.urlopen(url, timeout=2.0) as response:
            record.update(status=response.status, seq=json.loads(response.read())["seq"])
    except urllib.error.HTTPError as exc:
        record["status"] = exc.code
    except (urllib.error.URLError, OSError):
        pass  # not listening (yet): status stays null
    return record


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--connect", required=True)
    parser.add_argument("--camera", required=True)
    parser.add_argument("--gateway", default=None, metavar="URL")
    parser.add_argument("--poll", type=float, default=0.25)
    args = parser.parse_args()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    settings = bus.BusSettings(connect=(args.connect,), shared_memory=False)
    with bus.open_session(settings) as session:
        subscriber = session.declare_subscriber(bus.pose_key(args.camera), on_pose)
        emit({"kind": "ready", "t_ns": time.time_ns()})
        while not stop.wait(args.poll):
            if args.gateway:
                emit(poll_gateway(args.gateway))
        subscriber.undeclare()
    return 0


if __name__ == "__main__":
    sys.exit(main())
