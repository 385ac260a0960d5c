"""numba, configured once: compiled kernels are cached on disk in the depthpose cache.

Every kernel module imports ``njit`` from here, so the cache location is set before
numba compiles anything and a second start loads machine code instead of recompiling.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator

from depthpose.paths import cache_dir

os.environ.setdefault("NUMBA_CACHE_DIR", str(cache_dir() / "numba"))

import numba  # noqa: E402

njit = numba.njit
prange = numba.prange


@contextlib.contextmanager
def compile_notice(write: Callable[[str], None], message: str) -> Iterator[None]:
    """Call ``write(message)`` once, when numba first compiles a kernel inside the block: a first
    run (an empty cache) says why it is slow instead of being silent; a cached run says nothing
    (loading a kernel from the cache is no compilation)."""
    from numba.core import event

    class Notice(event.Listener):
        said = False

        def on_start(self, ev: event.Event) -> None:
            if not self.said:
                self.said = True
                write(message)

        def on_end(self, ev: event.Event) -> None:
            pass

    with event.install_listener("numba:compile", Notice()):
        yield
