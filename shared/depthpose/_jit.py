"""numba, configured once: compiled kernels are cached on disk in the depthpose cache.

Every kernel module imports ``njit`` from here, so the cache location is set before
numba compiles anything and a second start loads machine code instead of recompiling.
"""

from __future__ import annotations

import os

from depthpose.paths import cache_dir

os.environ.setdefault("NUMBA_CACHE_DIR", str(cache_dir() / "numba"))

import numba  # noqa: E402

njit = numba.njit
prange = numba.prange
