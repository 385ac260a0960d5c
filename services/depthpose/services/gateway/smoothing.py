"""Smoothed poses on request: ``?smooth=1`` or ``?smoothing=one-euro&min_cutoff=..&beta=..&d_cutoff=..``
on ``GET /api/v1/cameras/{camera}/pose`` and ``WS /ws/pose`` (the One Euro filter,
:mod:`depthpose.smoothing`; off by default: the raw poses).

A WebSocket filters its own stream (:class:`depthpose.client.PoseSmoother` per connection). The
pose route answers one pose at a time, so the gateway keeps, per filter setting asked for, a
smoothed stream fed by every pose as it arrives (:class:`SmoothedPoses`): the first request with
a setting starts it (that answer is the raw pose: a One Euro filter's first output is its input),
the next ones get the filtered newest pose. At most :data:`MAX_SETTINGS` settings are kept, and a
setting nobody asked for in :data:`IDLE_S` seconds is dropped, so requests with ever new
parameters cannot grow the gateway's memory or its work per pose.
"""

from __future__ import annotations

import collections
import threading
import time
from typing import Annotated, Literal

from fastapi import Depends, Query
from starlette.requests import HTTPConnection

from depthpose.client import PoseSmoother, SkeletonPose
from depthpose.messages import MAX_TRACKED_PEOPLE
from depthpose.services.gateway.state import MAX_CAMERAS
from depthpose.smoothing import OneEuroSettings

#: Filter settings the pose route keeps a smoothed stream for, at most.
MAX_SETTINGS = 8
#: A smoothed stream nobody asked for in this long is dropped (seconds).
IDLE_S = 60.0

_DEFAULT = OneEuroSettings()


def smoothing_query(
    smooth: Annotated[bool, Query(description="1: smooth the joint positions (the default One Euro filter)")] = False,
    smoothing: Annotated[
        Literal["off", "one-euro"] | None,
        Query(description="off (the raw poses, the default) or one-euro; its parameters below"),
    ] = None,
    min_cutoff: Annotated[
        float | None, Query(gt=0, le=1000, description=f"Hz, cutoff at rest (default {_DEFAULT.min_cutoff:g})")
    ] = None,
    beta: Annotated[
        float | None, Query(ge=0, le=1000, description=f"Hz per m/s of speed (default {_DEFAULT.beta:g})")
    ] = None,
    d_cutoff: Annotated[
        float | None, Query(gt=0, le=1000, description=f"Hz, cutoff of the speed (default {_DEFAULT.d_cutoff:g})")
    ] = None,
) -> OneEuroSettings | None:
    """The filter a request asks for, or None (the raw poses). A parameter of the filter alone
    asks for it too; ``smoothing=off`` wins over everything."""
    given = {k: v for k, v in (("min_cutoff", min_cutoff), ("beta", beta), ("d_cutoff", d_cutoff)) if v is not None}
    if smoothing == "off" or not (smooth or smoothing == "one-euro" or given):
        return None
    return OneEuroSettings(**given)


#: The filter of a request (None: raw), from its query parameters.
SmoothingDep = Annotated[OneEuroSettings | None, Depends(smoothing_query)]


class SmoothedPoses:
    """The newest smoothed pose of every camera, per filter setting asked for (see the module
    docstring); :meth:`observe` is called with every pose as it arrives (any thread)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        #: settings -> (its smoother, (camera, person) -> the newest smoothed pose's JSON (at most MAX_CAMERAS,
        #: the longest quiet dropped first), when last asked for)
        self._streams: collections.OrderedDict[
            OneEuroSettings, tuple[PoseSmoother, collections.OrderedDict[tuple[str, int], str], list[float]]
        ] = collections.OrderedDict()

    def observe(self, pose: SkeletonPose) -> None:
        now = time.monotonic()
        with self._lock:
            for settings in [s for s, (_, _, asked) in self._streams.items() if now - asked[0] > IDLE_S]:
                del self._streams[settings]
            for smoother, latest, _ in self._streams.values():
                key = (pose.camera, pose.person)
                latest[key] = smoother(pose).to_json()
                latest.move_to_end(key)
                while len(latest) > MAX_CAMERAS * MAX_TRACKED_PEOPLE:
                    latest.popitem(last=False)

    def latest(self, settings: OneEuroSettings, raw: SkeletonPose) -> str:
        """The newest smoothed pose of the camera and person of ``raw`` (their newest pose), as JSON."""
        with self._lock:
            found = self._streams.get(settings)
            if found is None:
                found = self._streams[settings] = (PoseSmoother(settings), collections.OrderedDict(), [0.0])
                while len(self._streams) > MAX_SETTINGS:
                    self._streams.popitem(last=False)
            self._streams.move_to_end(settings)
            smoother, latest, asked = found
            asked[0] = time.monotonic()
            key = (raw.camera, raw.person)
            text = latest.get(key)
            if text is None:  # a new setting, camera or person: it starts at the newest pose
                text = latest[key] = smoother(raw).to_json()
            return text


def get_smoothed(connection: HTTPConnection) -> SmoothedPoses:
    """The smoothed streams of the app serving ``connection`` (set by the app's lifespan)."""
    return connection.app.state.smoothed


SmoothedDep = Annotated[SmoothedPoses, Depends(get_smoothed)]
