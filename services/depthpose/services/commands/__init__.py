"""The ``depthpose`` commands that start services: ``up``, ``service``, ``router`` (:mod:`.up`),
``bench pipeline``, ``bench soak`` and ``bench faults``; :mod:`depthpose.cli` registers them."""
