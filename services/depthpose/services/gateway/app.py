"""The gateway's FastAPI application: :func:`create_app` (its routers' dependencies: :mod:`.deps`).

The lifespan owns the zenoh session: it builds the :class:`GatewayState`, opens the session
on a thread (a client session waits for its router; HTTP answers meanwhile) and closes it
at shutdown.  Nothing zenoh exists before start-up, so a server that forks workers opens
one session per worker, after the fork.
"""

from __future__ import annotations

import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from depthpose import __version__
from depthpose.services.gateway.auth import TokenMiddleware
from depthpose.services.gateway.errors import add_error_handlers
from depthpose.services.gateway.routers import cameras, health, metrics, skeleton, stream, viewer
from depthpose.services.gateway.settings import GatewaySettings
from depthpose.services.gateway.smoothing import SmoothedPoses
from depthpose.services.gateway.state import GatewayState

DESCRIPTION = """Read-only HTTP and WebSocket access to the depthpose poses, metrics and services.

Poses: `GET /api/v1/cameras/{camera}/pose` (the latest), `WS /ws/pose?camera=ID` (every pose, as the
same JSON). Positions are metres in the camera frame (Kinect SDK axes: +X to the camera's left, +Y up,
+Z forward). The live viewer is at `/`.
"""


def create_app(settings: GatewaySettings) -> FastAPI:
    """The gateway app for ``settings`` (its zenoh session opens at start-up)."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        state = GatewayState(
            settings.node.bus,
            camera=settings.node.camera,
            require=settings.require,
            depth_preview=settings.depth_preview,
            window=settings.window,
            websocket_queue=settings.websocket_queue,
        )
        app.state.gateway = state
        app.state.prometheus = metrics.PrometheusMetrics(state)  # a registry of this app's own
        app.state.smoothed = SmoothedPoses()  # the pose route's ?smooth=1 streams
        state.pose_observers += [app.state.prometheus.observe, app.state.smoothed.observe]
        app.state.allow_origins = settings.allow_origins
        threading.Thread(target=state.connect, name="zenoh-open", daemon=True).start()
        try:
            yield
        finally:
            state.close()

    app = FastAPI(title="depthpose gateway", version=__version__, description=DESCRIPTION, lifespan=lifespan)
    add_error_handlers(app)
    if settings.token is not None:
        app.add_middleware(TokenMiddleware, token=settings.token)
    for module in (cameras, skeleton, metrics, health, stream, viewer):
        app.include_router(module.router)
    app.mount("/static", StaticFiles(directory=viewer.STATIC_DIR), name="static")
    return app
