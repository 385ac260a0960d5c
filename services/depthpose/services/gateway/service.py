"""The gateway service: HTTP API, WebSocket pose stream and live viewer (FastAPI + uvicorn).

Subscribes to the poses, metrics, depth frames and liveliness of every camera and serves,
read-only, on http://127.0.0.1:8000 by default (``--host``, ``--port``):

- ``GET /api/v1/cameras``, ``/api/v1/cameras/{camera}``, ``/api/v1/cameras/{camera}/pose``
  (404 unknown camera, 503 + Retry-After before the first pose),
  ``/api/v1/cameras/{camera}/depth.png``, ``/api/v1/skeleton``;
- ``GET /api/v1/metrics`` (per stage: frames, fps, latency p50/p95/p99, drops, rejected
  messages) and ``GET /metrics`` (the same in Prometheus text format);
- ``GET /health`` (200, or 503 when zenoh is down or a required service has no live instance);
- ``WS /ws/pose?camera=ID`` (every pose as JSON);
- ``/`` the viewer page, ``/docs`` and ``/openapi.json``.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import threading
import time
from pathlib import Path

from depthpose import bus
from depthpose.services.gateway.auth import TOKEN_ENV
from depthpose.services.gateway.settings import PIPELINE, GatewaySettings

log = logging.getLogger(__name__)

NAME = "gateway"
#: How often the gateway checks that its supervisor still runs (seconds).
SUPERVISOR_CHECK_S = 0.5


def add_options(parser: argparse.ArgumentParser) -> None:
    d = GatewaySettings()
    parser.add_argument(
        "--camera-id",
        default=bus.DEFAULT_CAMERA,
        metavar="ID",
        help=f"the camera /health expects (default {bus.DEFAULT_CAMERA}); every camera on the network is served",
    )
    http = parser.add_argument_group("http")
    http.add_argument("--host", default=d.host, help=f"address to listen on (default {d.host})")
    http.add_argument("--port", type=int, default=d.port, help=f"port to listen on (default {d.port})")
    http.add_argument(
        "--require",
        nargs="*",
        choices=PIPELINE,
        default=list(d.require),
        metavar="SERVICE",
        help=f"services /health needs for each camera (default: {' '.join(d.require)})",
    )
    http.add_argument(
        "--depth-preview",
        action=argparse.BooleanOptionalAction,
        default=d.depth_preview,
        help="subscribe to the depth frames to serve depth.png (default on)",
    )
    http.add_argument(
        "--window",
        type=int,
        default=d.window,
        metavar="N",
        help=f"latency percentiles over the last N poses (default {d.window})",
    )
    http.add_argument(
        "--websocket-queue",
        type=int,
        default=d.websocket_queue,
        metavar="N",
        help=f"poses a WebSocket client may fall behind by before losing the oldest (default {d.websocket_queue})",
    )
    http.add_argument(
        "--allow-origin",
        nargs="+",
        default=list(d.allow_origins),
        metavar="ORIGIN",
        help="web pages (origins such as http://game.example:8080, or *) that may open WS /ws/pose besides "
        "the gateway's own viewer; clients that send no Origin (not browsers) are always let in",
    )
    http.add_argument(
        "--token-file",
        type=Path,
        metavar="FILE",
        help="require the token in FILE (its first line) as `Authorization: Bearer TOKEN` on every route but "
        f"/health, the viewer's page and the API docs (default: ${TOKEN_ENV}, if set; else no token)",
    )
    bus.add_bus_options(parser)


def read_token(path: Path | None) -> str | None:
    """The gateway's token: the first line of ``path``, else ``$DEPTHPOSE_GATEWAY_TOKEN``, else None."""
    if path is None:
        return os.environ.get(TOKEN_ENV, "").strip() or None
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise ValueError(f"cannot read the token file {path}: {exc.strerror or exc}") from None
    if not lines or not lines[0].strip():
        raise ValueError(f"the token file {path} is empty")
    return lines[0].strip()


def settings_from(ns: argparse.Namespace, *, data_dir: Path | None = None) -> GatewaySettings:
    node = bus.NodeSettings(bus=bus.bus_settings(ns), camera=ns.camera_id)
    return GatewaySettings(
        node=node,
        host=ns.host,
        port=ns.port,
        require=tuple(ns.require),
        depth_preview=ns.depth_preview,
        window=ns.window,
        websocket_queue=ns.websocket_queue,
        allow_origins=tuple(ns.allow_origin),
        token=read_token(ns.token_file),
    )


def main(settings: GatewaySettings) -> int:
    """Serve until SIGINT or SIGTERM (or until the supervisor is gone); 1 when it cannot listen."""
    import uvicorn

    from depthpose.services.gateway.app import create_app

    if not bus.await_promotion():  # a standby binds its port once promoted
        return 0
    config = uvicorn.Config(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        log_config=None,
        access_log=False,
        lifespan="on",
        ws="websockets-sansio",
    )
    server = uvicorn.Server(config)

    def watch_supervisor() -> None:
        while not server.should_exit:
            if bus.supervisor_gone():
                log.warning("gateway: the supervisor is gone; stopping")
                server.should_exit = True
            time.sleep(SUPERVISOR_CHECK_S)

    threading.Thread(target=watch_supervisor, name="supervisor-watch", daemon=True).start()
    bus.announce_warm()  # nothing to compile: its standby may start
    log.info("gateway: http://%s:%d/ (viewer), /docs (API)", settings.host, settings.port)
    # uvicorn handles SIGINT/SIGTERM while it runs, then raises the signal again for the
    # handler it found: this one, so that a stop on a signal exits 0 like the other services.
    previous = {s: signal.signal(s, lambda signum, frame: None) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        server.run()
    except SystemExit as exc:  # uvicorn exits when it cannot bind
        return int(exc.code or 1)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0 if server.started else 1
