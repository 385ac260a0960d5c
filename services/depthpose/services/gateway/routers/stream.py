"""``WS /ws/pose?camera=ID&person=N``: every pose of a camera (or of all cameras) as it arrives.

Each message is one person's pose as JSON text (a frame with two tracked people: two messages;
``person=N``: only that person's) (``?smooth=1``: its positions smoothed, see
:mod:`..smoothing`), the schema of ``GET /api/v1/cameras/{camera}/pose``
(:class:`depthpose.client.SkeletonPose`).  The server only sends; a client that falls behind by more
than the gateway's WebSocket queue loses the oldest poses (counted in the metrics).  An
invalid ``camera`` is refused before the handshake with HTTP's 422, a camera the gateway does
not know with HTTP's 404 (``GET /api/v1/cameras/{camera}/pose`` answers the same), the JSON
body included (:mod:`..errors`).

A browser sends the page's ``Origin``: only the gateway's own pages (the viewer) and the
origins of ``--allow-origin`` may open the stream, so that another web page open in the user's
browser cannot read a local gateway's poses (refused: 403 before the handshake).  A client
that sends no ``Origin`` (a game, ``websockets``, ``depthpose watch``) is not a web page and is
let in.
"""

from __future__ import annotations

import asyncio
from typing import Annotated
from urllib.parse import urlsplit

from fastapi import APIRouter, Query, WebSocket, WebSocketDisconnect
from pydantic import AfterValidator

from depthpose import bus
from depthpose.client import PoseSmoother, SkeletonPose
from depthpose.services.gateway.deps import StateDep
from depthpose.services.gateway.errors import deny, unknown_camera
from depthpose.services.gateway.smoothing import SmoothingDep

router = APIRouter(tags=["stream"])

CameraQuery = Annotated[
    str | None,
    Query(description="camera id; absent: every camera", max_length=64),
    AfterValidator(lambda c: c if c is None else bus.check_camera_id(c)),
]
PersonQuery = Annotated[int | None, Query(description="a person's id; absent: everyone", ge=0, le=2**62)]


def origin_allowed(origin: str | None, host: str | None, allowed: tuple[str, ...]) -> bool:
    """Whether a WebSocket with this ``Origin`` header may open: none sent (not a browser), the
    gateway's own (its host and port are the request's ``Host``), or one of ``allowed`` (``*``:
    any)."""
    if origin is None or "*" in allowed or origin.rstrip("/") in {a.rstrip("/") for a in allowed}:
        return True
    return host is not None and urlsplit(origin).netloc.lower() == host.lower()


@router.websocket("/ws/pose")
async def pose_stream(
    websocket: WebSocket,
    state: StateDep,
    smoothing: SmoothingDep,
    camera: CameraQuery = None,
    person: PersonQuery = None,
) -> None:
    origin = websocket.headers.get("origin")
    if not origin_allowed(origin, websocket.headers.get("host"), websocket.app.state.allow_origins):
        state.refuse_websocket(origin or "")
        await websocket.close(code=1008)  # before accepting: the handshake is refused (403)
        return
    if camera is not None and camera not in state.cameras():
        await deny(websocket, 404, unknown_camera(camera, state.cameras()))
        return
    listener = state.listen(camera, asyncio.get_running_loop(), person)  # before accepting: no pose is missed
    try:
        await websocket.accept()
        smoother = None if smoothing is None else PoseSmoother(smoothing)  # this connection's own filter
        sender = asyncio.create_task(_send(websocket, listener, smoother))
        receiver = asyncio.create_task(_until_closed(websocket))
        try:
            await asyncio.wait((sender, receiver), return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in (sender, receiver):
                task.cancel()
            await asyncio.gather(sender, receiver, return_exceptions=True)
    finally:
        state.unlisten(listener)


async def _send(websocket: WebSocket, listener, smoother: PoseSmoother | None = None) -> None:
    while True:
        text = await listener.next()
        if smoother is not None:
            text = smoother(SkeletonPose.from_json(text)).to_json()
        await websocket.send_text(text)


async def _until_closed(websocket: WebSocket) -> None:
    """Read (and ignore) what the client sends until it disconnects."""
    try:
        while (await websocket.receive())["type"] != "websocket.disconnect":
            pass
    except WebSocketDisconnect:
        pass
