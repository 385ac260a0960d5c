"""``depthpose osc --target HOST:PORT``: poses as OSCeleton-style OSC messages over UDP."""

from __future__ import annotations

import argparse
import logging
import signal
import time

from depthpose import bus
from depthpose.cli import CommandError, positive_float
from depthpose.client import PoseSubscriber
from depthpose.osc import COORDINATES, OscBridge, OscSettings, parse_target

log = logging.getLogger(__name__)

#: Longest wait for a pose before checking for lost users and signals (seconds).
POLL_S = 0.2


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "osc",
        help="send the poses as OSC messages (OSCeleton style) to TouchDesigner, Processing, Max",
        description="Subscribe to the poses over zenoh and send OSCeleton-style messages over UDP: "
        "/joint (joint name, user, x, y, z) for each tracked or inferred joint of every pose, "
        "/new_user and /new_skel when a camera sees a person, /lost_user when it does not any "
        "more. Each person in view is a user, numbered as OSCeleton does (the smallest number free).",
    )
    parser.add_argument(
        "--target", required=True, metavar="HOST:PORT", help="where to send (OSCeleton's default port is 7110)"
    )
    parser.add_argument("--camera-id", default="*", metavar="ID", help="one camera (default: every camera)")
    parser.add_argument(
        "--coordinates",
        choices=COORDINATES,
        default=OscSettings.coordinates,
        help="normalised: OSCeleton's 0-1 image-like x, y and 0-7 z (default); raw: metres in the camera frame",
    )
    parser.add_argument(
        "--bundle",
        action=argparse.BooleanOptionalAction,
        default=OscSettings.bundle,
        help="the joints of one pose in one OSC bundle, as OSCeleton (default on)",
    )
    parser.add_argument(
        "--lost-after",
        type=positive_float,
        default=OscSettings.lost_after_s,
        metavar="S",
        help=f"a camera silent for S seconds loses its user (default {OscSettings.lost_after_s:g})",
    )
    parser.add_argument(
        "--smooth",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="smooth the joint positions with the One Euro filter's defaults (default off: the raw poses)",
    )
    parser.add_argument(
        "--mode", choices=("client", "peer"), default="client", help="zenoh mode (default client: through the router)"
    )
    parser.add_argument(
        "--connect",
        nargs="+",
        default=[bus.DEFAULT_ENDPOINT],
        metavar="ENDPOINT",
        help=f"zenoh endpoints (default {bus.DEFAULT_ENDPOINT})",
    )
    bus.add_connect_timeout_option(parser)
    parser.set_defaults(func=run_osc)


def run_osc(args: argparse.Namespace) -> int:
    try:
        target = parse_target(args.target)
        settings = OscSettings(coordinates=args.coordinates, bundle=args.bundle, lost_after_s=args.lost_after)
        bus.pose_key(args.camera_id)
        bus_settings = bus.BusSettings(
            mode=args.mode, connect=tuple(args.connect), connect_timeout_s=args.connect_timeout
        )
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    try:
        bridge = OscBridge(target, settings=settings)
    except OSError as exc:
        raise CommandError(f"cannot send to {args.target}: {exc}") from None
    with bridge:
        try:
            session = bus.open_session(bus_settings)
        except bus.NoRouterError as exc:
            raise CommandError(str(exc)) from None
        # Signals only set the flag from here on: until the session is open they end the process.
        stopping = []
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, lambda signum, frame: stopping.append(signum))
        smoothing = True if args.smooth else None
        with session, PoseSubscriber(args.camera_id, session=session, smoothing=smoothing) as poses:
            log.info("osc: poses of %s -> udp %s:%d", args.camera_id, *target)
            while not stopping:
                pose = poses.get(timeout=POLL_S)
                now = time.monotonic()
                if pose is not None:
                    bridge.handle(pose, now)
                bridge.check_lost(now)
    return 0
