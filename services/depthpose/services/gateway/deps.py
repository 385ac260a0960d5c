"""The dependencies the gateway's routers declare: ``StateDep``, the :class:`GatewayState` of the app.

The app (:mod:`.app`) stores the state at start-up; the routers read it through these, so
that neither imports the other.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends
from starlette.requests import HTTPConnection

from depthpose.services.gateway.state import GatewayState


def get_state(connection: HTTPConnection) -> GatewayState:
    """The gateway state of the app serving ``connection`` (set by the app's lifespan)."""
    return connection.app.state.gateway


StateDep = Annotated[GatewayState, Depends(get_state)]
