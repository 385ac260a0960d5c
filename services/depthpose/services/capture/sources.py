"""The names that capture plug-ins of the first release imported from here, kept for them.

Sources live in :mod:`depthpose.sources` now (``docs/cameras.md``); a new plug-in imports
``SourceFrame`` from :mod:`depthpose.sources.base`, as :mod:`depthpose.sources.example_plugin`
does.  A plug-in written against the old docstring's example
(``from depthpose.services.capture.sources import SourceFrame``) still runs unchanged.
"""

from depthpose.sources.base import FrameSource, SourceFrame

__all__ = ["FrameSource", "SourceFrame"]
