"""``/api/v1/cameras``: the cameras, their people, their latest poses and depth frame."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, Response
from pydantic import AfterValidator

from depthpose import bus
from depthpose.client import SkeletonPose
from depthpose.messages import MAX_PEOPLE_LISTED
from depthpose.services.gateway.deps import StateDep
from depthpose.services.gateway.errors import error_detail, unknown_camera
from depthpose.services.gateway.schemas import CameraInfo, CameraList, ErrorResponse, PeopleInfo
from depthpose.services.gateway.smoothing import SmoothedDep, SmoothingDep

router = APIRouter(prefix="/api/v1/cameras", tags=["cameras"])

#: A camera id in a path: 1-64 letters, digits, '_' or '-' (422 otherwise).
CameraId = Annotated[
    str,
    Path(description="camera id: 1-64 letters, digits, '_' or '-'", max_length=64),
    AfterValidator(bus.check_camera_id),
]

#: A person id in a path (422 otherwise).
PersonId = Annotated[int, Path(description="a person's id (>= 1), as `people` lists it", ge=1, le=2**62)]

#: Seconds a client should wait before asking again for what is not there yet.
RETRY_AFTER_S = 1


def _unknown(state, camera: str) -> HTTPException:
    return HTTPException(404, unknown_camera(camera, state.cameras()))


def _not_yet(error: str, message: str) -> HTTPException:
    return HTTPException(503, error_detail(error, message), headers={"Retry-After": str(RETRY_AFTER_S)})


@router.get("", response_model=CameraList, summary="Every camera known")
def list_cameras(state: StateDep) -> CameraList:
    """The configured camera and every camera with live services, poses or frames."""
    return CameraList(cameras=[state.camera_info(c) for c in state.cameras()])


@router.get("/{camera}", response_model=CameraInfo, responses={404: {"model": ErrorResponse}}, summary="One camera")
def get_camera(camera: CameraId, state: StateDep) -> CameraInfo:
    try:
        return state.camera_info(camera)
    except KeyError:
        raise _unknown(state, camera) from None


@router.get(
    "/{camera}/pose",
    response_model=SkeletonPose,
    summary="The latest pose of a camera",
    responses={
        404: {"model": ErrorResponse, "description": "unknown camera"},
        503: {"model": ErrorResponse, "description": "no pose yet (retry after Retry-After s)"},
    },
)
def get_pose(camera: CameraId, state: StateDep, smoothing: SmoothingDep, smoothed: SmoothedDep) -> Response:
    """The newest pose of the camera's main person (the nearest tracked one; of no one when no one
    is tracked), the same JSON as a WebSocket message of ``/ws/pose``; with ``smooth=1`` (or
    ``smoothing=one-euro`` and its parameters) its joint positions smoothed over the poses before
    it (docs/gateway.md, "Smoothing").  Every tracked person's: ``people/{person}/pose``."""
    pose, text = state.latest_pose(camera)
    if pose is not None and smoothing is not None:
        text = smoothed.latest(smoothing, pose)
    if text is None:
        if camera not in state.cameras():
            raise _unknown(state, camera)
        raise _not_yet(
            "no_pose_yet",
            f"camera {camera!r} has no pose yet (services: "
            f"{', '.join(state.camera_info(camera).services) or 'none alive'})",
        )
    return Response(text, media_type="application/json")


@router.get(
    "/{camera}/people",
    response_model=PeopleInfo,
    responses={404: {"model": ErrorResponse}},
    summary="The people in view of a camera",
)
def get_people(camera: CameraId, state: StateDep) -> PeopleInfo:
    """Everyone in view in the newest frame (nearest first: id, tracked / detected / hidden, where
    they stand, whether their pose is served) and the recent events (appeared, tracked, untracked, lost)."""
    try:
        return state.people(camera)
    except KeyError:
        raise _unknown(state, camera) from None


@router.get(
    "/{camera}/people/{person}/pose",
    response_model=SkeletonPose,
    summary="The latest pose of one tracked person",
    responses={
        404: {"model": ErrorResponse, "description": "unknown camera, or a person the newest frame does not track"},
    },
)
def get_person_pose(
    camera: CameraId, person: PersonId, state: StateDep, smoothing: SmoothingDep, smoothed: SmoothedDep
) -> Response:
    """The newest pose of ``person`` while the camera's newest frame tracks them (smoothing as for ``pose``)."""
    pose, text = state.latest_pose(camera, person)
    if pose is None or text is None:
        if camera not in state.cameras():
            raise _unknown(state, camera)
        tracked = [p.id for p in state.people(camera).people if p.has_pose][:MAX_PEOPLE_LISTED]
        raise HTTPException(
            404,
            error_detail(
                "unknown_person",
                f"camera {camera!r} tracks no person {person} now (tracked: {', '.join(map(str, tracked)) or 'none'})",
            ),
        )
    if smoothing is not None:
        text = smoothed.latest(smoothing, pose)
    return Response(text, media_type="application/json")


@router.get(
    "/{camera}/depth.png",
    summary="The latest depth frame as a picture",
    responses={
        200: {"content": {"image/png": {}}, "description": "colour-mapped depth: near red, far blue, no reading black"},
        404: {"model": ErrorResponse},
        503: {"model": ErrorResponse},
    },
    response_class=Response,
)
def get_depth_png(camera: CameraId, state: StateDep) -> Response:
    found = state.depth_png(camera)
    if found is None:
        if camera not in state.cameras():
            raise _unknown(state, camera)
        raise _not_yet(
            "no_frame_yet",
            f"camera {camera!r} has no depth frame yet"
            + ("" if state.depth_preview else " (the gateway runs without depth preview)"),
        )
    png, info = found
    return Response(png, media_type="image/png", headers={"Cache-Control": "no-store", "X-Frame-Seq": str(info.seq)})
