"""``/api/v1/skeleton``: the joint names and bones a pose refers to."""

from __future__ import annotations

from fastapi import APIRouter

from depthpose.services.gateway.schemas import Skeleton
from depthpose.skeleton import BONES, JOINT_NAMES, PARENTS, TRACKING_STATES

router = APIRouter(prefix="/api/v1", tags=["skeleton"])

FRAME = "camera frame of the Kinect SDK, metres: +X to the camera's left, +Y up, +Z forward (away from the camera)"


@router.get("/skeleton", response_model=Skeleton, summary="Joint names, parents and bones")
def get_skeleton() -> Skeleton:
    return Skeleton(
        joints=list(JOINT_NAMES),
        parents=[int(p) for p in PARENTS],
        bones=list(BONES),
        tracking_states=list(TRACKING_STATES),
        frame=FRAME,
    )
