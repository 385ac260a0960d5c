"""The gateway's error answers: bounded 422 bodies, and WebSocket refusals that read like HTTP's.

FastAPI's own 422 echoes every rejected input whole (an 8 kB camera id comes back as 8 kB);
here each string in an error is cut to :data:`MAX_ECHO` characters, saying how long it was.
A WebSocket refused before its handshake gets the HTTP answer the same request would get
(404 for an unknown camera, 422 for an invalid one, 401 without the token), body included,
through the ASGI denial-response extension (uvicorn supports it); a server without it closes
the handshake with 1008 and the message as the reason.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request, WebSocket
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError, WebSocketRequestValidationError
from fastapi.responses import JSONResponse

#: Longest piece of a client's input an error answer repeats (characters).
MAX_ECHO = 80
#: The longest close reason a WebSocket control frame carries (bytes: 125 less the code's 2).
_MAX_REASON = 123


def clipped(value: Any) -> Any:
    """``value`` with every string longer than :data:`MAX_ECHO` cut, and its length said."""
    if isinstance(value, str | bytes) and len(value) > MAX_ECHO:
        text = value if isinstance(value, str) else value.decode("utf-8", "replace")
        return f"{text[:MAX_ECHO]}... ({len(value)} characters)"
    if isinstance(value, dict):
        return {k: clipped(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clipped(v) for v in value]
    return value


def error_detail(error: str, message: str) -> dict[str, str]:
    """The ``detail`` of a 401, 403, 404 or 503 answer (:class:`.schemas.ErrorDetail`)."""
    return {"error": error, "message": message}


def unknown_camera(camera: str, known: list[str]) -> dict[str, str]:
    """The ``detail`` of the 404 for a camera the gateway does not know (HTTP and WebSocket)."""
    return error_detail("unknown_camera", f"no camera {camera!r}; known: {', '.join(known) or 'none'}")


async def deny(websocket: WebSocket, status: int, detail: Any, headers: dict[str, str] | None = None) -> None:
    """Refuse ``websocket`` before its handshake with the HTTP answer ``status`` and ``{"detail": detail}``."""
    if "websocket.http.response" in websocket.scope.get("extensions", {}):
        await websocket.send_denial_response(JSONResponse({"detail": detail}, status_code=status, headers=headers))
        return
    message = detail.get("message", "") if isinstance(detail, dict) else str(detail)
    await websocket.close(code=1008, reason=message.encode()[:_MAX_REASON].decode("utf-8", "ignore"))


async def _http_validation_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    return JSONResponse({"detail": clipped(jsonable_encoder(exc.errors()))}, status_code=422)


async def _websocket_validation_error(websocket: WebSocket, exc: Exception) -> None:
    assert isinstance(exc, WebSocketRequestValidationError)
    await deny(websocket, 422, clipped(jsonable_encoder(exc.errors())))


def add_error_handlers(app: FastAPI) -> None:
    """Install the bounded 422 answers of HTTP and WebSocket requests."""
    app.add_exception_handler(RequestValidationError, _http_validation_error)
    app.add_exception_handler(WebSocketRequestValidationError, _websocket_validation_error)
