"""The gateway's settings: :class:`GatewaySettings` and the pipeline services it watches.

Apart from :mod:`.service` so that the app (:mod:`.app`), the state (:mod:`.state`) and the
``depthpose up`` command read them without importing the service's entry point.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from depthpose import bus

#: The pipeline's services, in the order the metrics list them; /health requires them all by default.
PIPELINE: tuple[str, ...] = ("capture", "features", "lookup", "fusion")


@dataclass(frozen=True)
class GatewaySettings:
    """Options of the gateway (flags of the same names)."""

    node: bus.NodeSettings = bus.NodeSettings()  # zenoh, and the camera /health expects
    host: str = "127.0.0.1"  # loopback only by default
    port: int = 8000
    require: tuple[str, ...] = PIPELINE  # services /health needs per camera
    depth_preview: bool = True  # subscribe to the depth frames for depth.png
    window: int = 300  # poses the latency percentiles are taken over
    websocket_queue: int = 64  # poses a WebSocket client may fall behind by
    #: Web pages (origins, e.g. ``http://game.example:8080``) allowed to open ``WS /ws/pose``
    #: besides the gateway's own; ``*``: any. A client that sends no Origin (not a browser) is
    #: always let in.
    allow_origins: tuple[str, ...] = ()
    #: The bearer token every route but /health, the viewer's page and the API docs needs
    #: (:mod:`.auth`); None: none needed.
    token: str | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if not self.host:
            raise ValueError("`host` must be a host name or address, got ''")
        if not 1 <= self.port <= 65535:
            raise ValueError(f"`port` must be 1-65535, got {self.port}")
        unknown = set(self.require) - set(PIPELINE)
        if unknown:
            raise ValueError(f"`require` takes {', '.join(PIPELINE)}, got {', '.join(sorted(unknown))}")
        if self.token is not None and (not self.token or any(c.isspace() for c in self.token)):
            raise ValueError("the gateway's token must be a non-empty word without spaces")
        for name in ("window", "websocket_queue"):
            if getattr(self, name) < 1:
                raise ValueError(f"`{name}` must be >= 1, got {getattr(self, name)}")
