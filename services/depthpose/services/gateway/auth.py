"""The gateway's optional bearer token: :class:`TokenMiddleware`.

With a token set (``--token-file FILE`` or ``$DEPTHPOSE_GATEWAY_TOKEN``), every HTTP request
and WebSocket needs it, as ``Authorization: Bearer TOKEN`` or, for browsers (a WebSocket or an
``<img>`` cannot send the header), the query parameter ``token=TOKEN``; otherwise 401, counted
as rejected ``unauthorised``, a WebSocket refused before its handshake.  Open without it
(:data:`OPEN_PATHS`): ``/health`` (the container health check), the viewer's page and files
(they hold no data; the viewer sends the token of its address's ``#token=TOKEN``) and the
API description.
"""

from __future__ import annotations

import hmac
from urllib.parse import parse_qs

from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Receive, Scope, Send
from starlette.websockets import WebSocket

from depthpose.services.gateway.errors import deny, error_detail

#: Where the gateway reads its token when no ``--token-file`` is given.
TOKEN_ENV = "DEPTHPOSE_GATEWAY_TOKEN"
#: Routes served without the token (a browser asks for /favicon.ico by itself: 404, not 401).
OPEN_PATHS = frozenset({"/health", "/", "/favicon.ico", "/docs", "/docs/oauth2-redirect", "/openapi.json"})
OPEN_PREFIXES = ("/static/",)
_CHALLENGE = {"WWW-Authenticate": 'Bearer realm="depthpose"'}


def presented_token(scope: Scope) -> str | None:
    """The token a request carries: its bearer ``Authorization`` header, else its ``token`` query."""
    for name, value in scope.get("headers", ()):
        if name == b"authorization":
            scheme, _, token = value.decode("latin-1").partition(" ")
            return token.strip() if scheme.lower() == "bearer" else None
    found = parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token")
    return found[-1] if found else None


class TokenMiddleware:
    """Refuse (401) every request to a route outside :data:`OPEN_PATHS` without ``token``."""

    def __init__(self, app: ASGIApp, token: str) -> None:
        self.app = app
        self._token = token.encode()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        path = scope.get("path", "")
        if scope["type"] not in ("http", "websocket") or path in OPEN_PATHS or path.startswith(OPEN_PREFIXES):
            await self.app(scope, receive, send)
            return
        token = presented_token(scope)
        if token is not None and hmac.compare_digest(token.encode(), self._token):
            await self.app(scope, receive, send)
            return
        what = "no token" if token is None else "a wrong token"
        scope["app"].state.gateway.refuse_unauthorised(path, what)
        detail = error_detail(
            "unauthorised",
            f"{what}: this gateway needs its token as `Authorization: Bearer TOKEN` (or ?token=TOKEN)",
        )
        if scope["type"] == "http":
            await JSONResponse({"detail": detail}, status_code=401, headers=_CHALLENGE)(scope, receive, send)
        else:
            await deny(WebSocket(scope, receive, send), 401, detail, _CHALLENGE)
