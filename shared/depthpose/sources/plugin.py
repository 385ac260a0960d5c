"""Plug-in sources: ``MODULE:FACTORY``, a factory that makes a source from string options.

``--source plugin:MODULE:FACTORY`` (or ``--plugin MODULE:FACTORY``) with ``--plugin-option
KEY=VALUE ...`` imports ``MODULE`` and calls ``FACTORY(options)`` with the options as a
``dict[str, str]``; it must return a :class:`depthpose.sources.base.FrameSource`: an object with
``intrinsics``, ``background``, ``frames()`` and ``close()``.  A complete example that runs is
:mod:`depthpose.sources.example_plugin` (``docs/cameras.md``, "Plug-ins").
"""

from __future__ import annotations

import importlib

from depthpose.sources.base import FrameSource, SourceError


def plugin_source(spec: str, options: dict[str, str]) -> FrameSource:
    """The source a plug-in factory ``MODULE:FACTORY`` makes from ``options``."""
    module_name, _, factory_name = spec.partition(":")
    if not module_name or not factory_name:
        raise SourceError(f"`plugin` must be MODULE:FACTORY, got {spec!r}")
    try:
        factory = getattr(importlib.import_module(module_name), factory_name)
    except (ImportError, AttributeError) as exc:
        raise SourceError(f"cannot load the capture plug-in {spec!r}: {exc}") from None
    try:
        source = factory(dict(options))
    except SourceError:
        raise
    except Exception as exc:  # a driver's own error: one line, not a traceback
        raise SourceError(f"capture plug-in {spec!r} could not open its source: {type(exc).__name__}: {exc}") from None
    if not isinstance(source, FrameSource):
        raise SourceError(
            f"capture plug-in {spec!r} returned a {type(source).__name__}, which lacks "
            "intrinsics, background, frames() or close()"
        )
    return source
