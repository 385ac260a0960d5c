"""The depthpose services: thin Zenoh shells over the library.

One sub-package per service, each with a ``service`` module exposing ``NAME``,
``add_options(parser)``, ``settings_from(namespace, data_dir=...)`` and ``main(settings)``;
:data:`SERVICES` lists them in pipeline order.  :mod:`depthpose.services.supervisor` runs
them as separate processes (``depthpose up``).
"""

#: Service name -> module, in the order of the pipeline.
SERVICES: dict[str, str] = {
    "capture": "depthpose.services.capture.service",
    "features": "depthpose.services.features.service",
    "lookup": "depthpose.services.lookup.service",
    "fusion": "depthpose.services.fusion.service",
    "gateway": "depthpose.services.gateway.service",
}

#: What the first run of a stage's numba kernels costs (its ``warmup``, logged and reported while
#: it starts: :class:`depthpose.bus.ServiceNode`).
KERNELS_FIRST_RUN = (
    "numba compiles them on an empty cache, tens of seconds, and loads them from the depthpose cache after"
)
