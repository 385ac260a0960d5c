"""The ``depthpose`` commands that start services: ``up``, ``service``, ``router`` (:mod:`.up`),
``bench pipeline`` and ``bench soak``; :mod:`depthpose.cli` registers them."""
