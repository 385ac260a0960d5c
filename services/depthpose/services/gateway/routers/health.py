"""``/health``: which services are alive (liveliness); 503 when a required one is missing."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from depthpose.services.gateway.deps import StateDep
from depthpose.services.gateway.schemas import Health

router = APIRouter(tags=["health"])


@router.get(
    "/health",
    response_model=Health,
    summary="Service health",
    responses={503: {"model": Health, "description": "a required service is missing or zenoh is down"}},
)
def get_health(state: StateDep) -> JSONResponse:
    """200 when the zenoh session is connected and every required service has a live instance
    for the configured camera and every camera with a live pipeline service; 503 otherwise,
    with the reasons in ``problems``."""
    health = state.health()
    return JSONResponse(health.model_dump(mode="json"), status_code=200 if health.status == "ok" else 503)
