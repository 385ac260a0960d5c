# depthpose with docker-compose: the official zenoh router and every service as a container,
# all services zenoh clients of the router (by its service name, tcp/router:7447).
#
#   docker-compose up -d                          one simulated camera, cam0
#   docker-compose --profile cameras-2 up -d      cam0 and cam1 (cameras-3, cameras-4 likewise)
#   curl http://localhost:8000/api/v1/cameras/cam0/pose
#
# Settings (environment or a .env file beside this file):
#   DEPTHPOSE_IMAGE         the image built from deploy/Dockerfile (default depthpose:latest)
#   DEPTHPOSE_DATA          the reference data: a volume name (default depthpose-data, filled by
#                           `depthpose data fetch` at the first start) or a host directory
#   DEPTHPOSE_GATEWAY_PORT  host port of the gateway's HTTP API and viewer (default 8000)
#   DEPTHPOSE_GATEWAY_ADDRESS  host address it is published on (default 127.0.0.1: this host
#                           only; 0.0.0.0 for the network, then set DEPTHPOSE_GATEWAY_TOKEN)
#   DEPTHPOSE_GATEWAY_TOKEN the bearer token the gateway's API and WebSocket then need (default
#                           none; /health needs none; required by deploy/docker-compose.tls.yml)
#   DEPTHPOSE_ROUTER_PORT   host port of the router for zenoh clients on this host (default
#                           7447, bound to 127.0.0.1; see deploy/README.md for other machines)
# A real camera instead of the simulator: override a capture service's command in
# docker-compose.override.yml (`service capture --plugin MODULE:FACTORY ...`).
# TLS and access control: add -f deploy/docker-compose.tls.yml (see deploy/README.md).

x-depthpose: &depthpose
  image: ${DEPTHPOSE_IMAGE:-depthpose:latest}
  build:
    context: .
    dockerfile: deploy/Dockerfile
  init: true
  restart: unless-stopped
  depends_on:
    - router
  volumes:
    - ${DEPTHPOSE_DATA:-depthpose-data}:/data
    - depthpose-cache:/cache
  stop_grace_period: 15s

# The options every service takes from deploy/zenoh/services.toml, plus its camera.
x-environment: &environment
  DEPTHPOSE_CONFIG: /etc/depthpose/zenoh/services.toml
  DEPTHPOSE_ZENOH_CONNECT: tcp/router:7447

# A service is healthy while its liveliness token is on the router (depthpose health);
# the first start may fetch the data and build the pose database, hence the long grace.
x-healthcheck: &healthcheck
  interval: 30s
  timeout: 20s
  retries: 3
  start_period: 600s

services:
  router:
    image: eclipse/zenoh:1.10.2          # the same zenoh as the Python package (eclipse-zenoh 1.10.2)
    init: true
    restart: unless-stopped
    command: ["-c", "/etc/depthpose/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh:/etc/depthpose/zenoh:ro
    ports:
      - "127.0.0.1:${DEPTHPOSE_ROUTER_PORT:-7447}:7447"
    healthcheck:
      test: ["CMD-SHELL", "nc -z 127.0.0.1 7447 || exit 1"]
      interval: 10s
      timeout: 5s
      retries: 3

  gateway:
    <<: *depthpose
    command: ["service", "gateway", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam0            # the camera /health requires; every camera is served
      DEPTHPOSE_GATEWAY_TOKEN: ${DEPTHPOSE_GATEWAY_TOKEN:-}   # empty: no token
    ports:
      - "${DEPTHPOSE_GATEWAY_ADDRESS:-127.0.0.1}:${DEPTHPOSE_GATEWAY_PORT:-8000}:8000"
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=10)"]
      start_period: 60s

  # --- camera cam0
  capture-cam0:
    <<: *depthpose
    command: ["service", "capture", "--seed", "0", "--wait-for", "features", "lookup", "fusion"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam0
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "depthpose", "health", "capture", "--this-host"]
  features-cam0:
    <<: *depthpose
    command: ["service", "features"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam0
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "depthpose", "health", "features", "--this-host"]
  lookup-cam0:
    <<: *depthpose
    command: ["service", "lookup"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam0
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "depthpose", "health", "lookup", "--this-host"]
  fusion-cam0:
    <<: *depthpose
    command: ["service", "fusion"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam0
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "depthpose", "health", "fusion", "--this-host"]

  # --- camera cam1 (profiles cameras-2 and up)
  capture-cam1:
    <<: *depthpose
    profiles: [cameras-2, cameras-3, cameras-4]
    command: ["service", "capture", "--seed", "1", "--wait-for", "features", "lookup", "fusion"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam1
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "depthpose", "health", "capture", "--this-host"]
  features-cam1:
    <<: *depthpose
    profiles: [cameras-2, cameras-3, cameras-4]
    command: ["service", "features"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam1
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "depthpose", "health", "features", "--this-host"]
  lookup-cam1:
    <<: *depthpose
    profiles: [cameras-2, cameras-3, cameras-4]
    command: ["service", "lookup"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam1
    depends_on:              # cam0's lookup builds the shared pose database first
      router:
        condition: service_started
      lookup-cam0:
        condition: service_healthy
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "depthpose", "health", "lookup", "--this-host"]
  fusion-cam1:
    <<: *depthpose
    profiles: [cameras-2, cameras-3, cameras-4]
    command: ["service", "fusion"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam1
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "depthpose", "health", "fusion", "--this-host"]

  # --- camera cam2 (profiles cameras-3 and up)
  capture-cam2:
    <<: *depthpose
    profiles: [cameras-3, cameras-4]
    command: ["service", "capture", "--seed", "2", "--wait-for", "features", "lookup", "fusion"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam2
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "depthpose", "health", "capture", "--this-host"]
  features-cam2:
    <<: *depthpose
    profiles: [cameras-3, cameras-4]
    command: ["service", "features"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam2
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "depthpose", "health", "features", "--this-host"]
  lookup-cam2:
    <<: *depthpose
    profiles: [cameras-3, cameras-4]
    command: ["service", "lookup"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam2
    depends_on:              # cam0's lookup builds the shared pose database first
      router:
        condition: service_started
      lookup-cam0:
        condition: service_healthy
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "depthpose", "health", "lookup", "--this-host"]
  fusion-cam2:
    <<: *depthpose
    profiles: [cameras-3, cameras-4]
    command: ["service", "fusion"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam2
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "depthpose", "health", "fusion", "--this-host"]

  # --- camera cam3 (profiles cameras-4 and up)
  capture-cam3:
    <<: *depthpose
    profiles: [cameras-4]
    command: ["service", "capture", "--seed", "3", "--wait-for", "features", "lookup", "fusion"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam3
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "depthpose", "health", "capture", "--this-host"]
  features-cam3:
    <<: *depthpose
    profiles: [cameras-4]
    command: ["service", "features"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam3
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "depthpose", "health", "features", "--this-host"]
  lookup-cam3:
    <<: *depthpose
    profiles: [cameras-4]
    command: ["service", "lookup"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam3
    depends_on:              # cam0's lookup builds the shared pose database first
      router:
        condition: service_started
      lookup-cam0:
        condition: service_healthy
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "depthpose", "health", "lookup", "--this-host"]
  fusion-cam3:
    <<: *depthpose
    profiles: [cameras-4]
    command: ["service", "fusion"]
    environment:
      <<: *environment
      DEPTHPOSE_CAMERA_ID: cam3
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "depthpose", "health", "fusion", "--this-host"]

volumes:
  depthpose-data:
  depthpose-cache:
