"""The gateway's routers, one per resource (see :func:`depthpose.services.gateway.app.create_app`)."""
