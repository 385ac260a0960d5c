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
