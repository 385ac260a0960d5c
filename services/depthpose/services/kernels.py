"""numba compilations in progress: what keeps a stage from its output that is not a fault.

A stage's first frame, or the first person in view, runs kernels that numba compiles on an
empty cache (tens of seconds; loaded from the depthpose cache after, with no compilation).
:func:`compiling` names those being compiled now; the nodes' watchdog does not call a stage
that compiles degraded (:meth:`depthpose.bus.ServiceNode.busy`), and each compilation is logged.
"""

from __future__ import annotations

import logging
import threading
import time

from numba.core import event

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
