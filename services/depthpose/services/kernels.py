"""numba kernels of the stages: the compilations in progress (what keeps a stage from its output
that is not a fault), and the warm-up of a standby process.

A stage's first frame, or the first person in view, runs kernels that numba compiles on an
empty cache (tens of seconds; loaded from the depthpose cache after, with no compilation).
:func:`compiling` names those being compiled now; the nodes' watchdog does not call a stage
that compiles degraded (:meth:`depthpose.bus.ServiceNode.busy`), and each compilation is logged.
A standby (:func:`depthpose.bus.await_promotion`) runs its stage once on a frame of its own
(:func:`warm_up_frame`) before it waits, so that a promoted standby loads nothing more.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
from numba.core import event

from depthpose.body import BodyModel
from depthpose.camera import Intrinsics
from depthpose.tracker.database import PoseDatabase
from depthpose.tracker.preprocess import PrepParams
from depthpose.tracker.tracker import DatabaseLookup, FeatureExtractor, FrameFeatures, Fusion

log = logging.getLogger(__name__)


class _Compilations(event.Listener):
    """The kernels numba compiles now (a kernel may compile others inside: a stack)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._active: list[tuple[str, float]] = []

    def on_start(self, ev: event.Event) -> None:
        name = getattr(ev.data["dispatcher"].py_func, "__qualname__", "?")
        with self._lock:
            self._active.append((name, time.monotonic()))
        log.info("compiling the numba kernel %s (cached for the next start)", name)

    def on_end(self, ev: event.Event) -> None:
        with self._lock:
            name, started = self._active.pop()
        log.info("compiled %s in %.1f s", name, time.monotonic() - started)

    def describe(self) -> str | None:
        with self._lock:
            if not self._active:
                return None
            name, started = self._active[0]
        return f"numba compiling {name} for {time.monotonic() - started:.0f} s"


_COMPILATIONS = _Compilations()
event.register("numba:compile", _COMPILATIONS)


def compiling() -> str | None:
    """What numba compiles in this process now (the outermost kernel, and for how long), or None."""
    return _COMPILATIONS.describe()


# ----------------------------------------------------------------------------- warm-up


def warm_up_frame() -> tuple[np.ndarray, np.ndarray, Intrinsics]:
    """(depth, background, camera): the simulator's stand-in person 2.5 m from an SR4000 in its
    room, and the room alone (uint16 millimetres): a frame that runs a stage's kernels."""
    from depthpose.camera import SR4000
    from depthpose.sim.render import render_depth
    from depthpose.sim.scene import Scene, stand_in_body

    scene = Scene()
    vertices, faces = stand_in_body(distance_m=2.5, floor_y=scene.floor_y)
    room = scene.background_depth(SR4000)
    with_person = scene.compose(render_depth(vertices, faces, SR4000), SR4000)

    def mm(metres: np.ndarray) -> np.ndarray:
        return np.where(np.isfinite(metres), np.round(metres * 1000.0), 0).astype(np.uint16)

    return mm(with_person), mm(room), SR4000


def warm_up_features() -> FrameFeatures:
    """The features stage once on :func:`warm_up_frame` (a standby's warm-up: loads its kernels):
    the people found, and the features of the person's readings."""
    from depthpose.tracker.multi import PeopleTracker

    depth, background, camera = warm_up_frame()
    in_view = PeopleTracker().update(depth, camera, background, t=0.0)
    readings = in_view.readings_of(depth, in_view.tracked[0]) if in_view.tracked else depth
    return FeatureExtractor(PrepParams()).extract(readings, camera, background)


def warm_up_lookup(body: BodyModel, database: PoseDatabase) -> None:
    """The lookup once on :func:`warm_up_frame`."""
    DatabaseLookup(body, database).hypothesis(warm_up_features(), None)


def warm_up_fusion(body: BodyModel) -> None:
    """Fusion once on :func:`warm_up_frame`, from the rest pose."""
    features = warm_up_features()
    Fusion(body).fuse(features, None, DatabaseLookup(body, None).hypothesis(features, None))
