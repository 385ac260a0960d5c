"""Where depthpose finds its data and keeps its caches.

Data directory, first match wins:
1. the ``--data DIR`` option or the ``DEPTHPOSE_DATA`` environment variable;
2. ``../shared/data`` beside the repository checkout, when present;
3. the user data directory, ``$XDG_DATA_HOME/depthpose`` (``~/.local/share/depthpose``),
   which ``depthpose data fetch`` fills.

Caches (built body models, numba's compiled kernels) live in
``$DEPTHPOSE_CACHE`` or ``$XDG_CACHE_HOME/depthpose`` (``~/.cache/depthpose``).
"""

from __future__ import annotations

import os
from pathlib import Path

#: The repository root when running from a checkout (pyproject.toml beside shared/depthpose/).
_REPO_ROOT = Path(__file__).resolve().parents[2]


def user_data_dir() -> Path:
    base = os.environ.get("XDG_DATA_HOME") or os.path.join(os.path.expanduser("~"), ".local", "share")
    return Path(base) / "depthpose"


def cache_dir() -> Path:
    explicit = os.environ.get("DEPTHPOSE_CACHE")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "depthpose"


def data_dir_candidates(explicit: str | os.PathLike | None = None) -> list[tuple[str, Path]]:
    """The data directories in the order they are tried, each with where it came from."""
    found: list[tuple[str, Path]] = []
    if explicit:
        found.append(("--data", Path(explicit)))
    elif os.environ.get("DEPTHPOSE_DATA"):
        found.append(("DEPTHPOSE_DATA", Path(os.environ["DEPTHPOSE_DATA"])))
    if (_REPO_ROOT / "pyproject.toml").exists():
        found.append(("beside the repository", _REPO_ROOT.parent / "shared" / "data"))
    found.append(("user data directory", user_data_dir()))
    return found


def choose_data_dir(explicit: str | os.PathLike | None = None) -> tuple[str, Path]:
    """The data directory to use and where it came from (a label of :func:`data_dir_candidates`).

    An explicit directory (``--data`` or ``DEPTHPOSE_DATA``) is used as given even if it
    does not exist, so that a typo gives a clear "missing" error instead of a silent fallback.
    Otherwise the first candidate that exists wins, and the user data directory when none does.
    """
    candidates = data_dir_candidates(explicit)
    if explicit or os.environ.get("DEPTHPOSE_DATA"):
        return candidates[0]
    for label, path in candidates:
        if path.is_dir():
            return label, path
    return candidates[-1]


def resolve_data_dir(explicit: str | os.PathLike | None = None) -> Path:
    """The data directory to use (see the module docstring for the order)."""
    return choose_data_dir(explicit)[1]
