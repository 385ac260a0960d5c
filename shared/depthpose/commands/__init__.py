"""Sub-commands of the ``depthpose`` CLI (see :mod:`depthpose.cli`)."""
