# TLS with mutual authentication and access control for docker-compose.yml:
#
#   bash deploy/zenoh/make-certs.sh deploy/certs        # once; see deploy/README.md
#   docker-compose -f docker-compose.yml -f deploy/docker-compose.tls.yml up -d
#
# The router runs deploy/zenoh/router-acl.json5 (TLS only, client certificates required, the
# access rules keyed on their common names); every service connects over tls/router:7447
# with its own certificate, mounted where deploy/zenoh/client-tls.json5 looks for it.
# DEPTHPOSE_CERTS names the certificate directory (default ./deploy/certs); DEPTHPOSE_GATEWAY_TOKEN
# (required) the bearer token of the gateway's HTTP API and WebSocket.  The services run
# as uid 10001: their private keys must be readable by it (chown 10001 deploy/certs/*-key.pem).

x-tls-environment: &tls-environment
  DEPTHPOSE_CONFIG: /etc/depthpose/zenoh/services-tls.toml
  DEPTHPOSE_ZENOH_CONNECT: tls/router:7447

x-tls-capture: &tls-capture
  environment: *tls-environment
  volumes:
    - ${DEPTHPOSE_CERTS:-./deploy/certs}/ca.pem:/etc/depthpose/certs/ca.pem:ro
    - ${DEPTHPOSE_CERTS:-./deploy/certs}/capture.pem:/etc/depthpose/certs/client.pem:ro
    - ${DEPTHPOSE_CERTS:-./deploy/certs}/capture-key.pem:/etc/depthpose/certs/client-key.pem:ro

x-tls-features: &tls-features
  environment: *tls-environment
  volumes:
    - ${DEPTHPOSE_CERTS:-./deploy/certs}/ca.pem:/etc/depthpose/certs/ca.pem:ro
    - ${DEPTHPOSE_CERTS:-./deploy/certs}/features.pem:/etc/depthpose/certs/client.pem:ro
    - ${DEPTHPOSE_CERTS:-./deploy/certs}/features-key.pem:/etc/depthpose/certs/client-key.pem:ro

x-tls-lookup: &tls-lookup
  environment: *tls-environment
  volumes:
    - ${DEPTHPOSE_CERTS:-./deploy/certs}/ca.pem:/etc/depthpose/certs/ca.pem:ro
    - ${DEPTHPOSE_CERTS:-./deploy/certs}/lookup.pem:/etc/depthpose/certs/client.pem:ro
    - ${DEPTHPOSE_CERTS:-./deploy/certs}/lookup-key.pem:/etc/depthpose/certs/client-key.pem:ro

x-tls-fusion: &tls-fusion
  environment: *tls-environment
  volumes:
    - ${DEPTHPOSE_CERTS:-./deploy/certs}/ca.pem:/etc/depthpose/certs/ca.pem:ro
    - ${DEPTHPOSE_CERTS:-./deploy/certs}/fusion.pem:/etc/depthpose/certs/client.pem:ro
    - ${DEPTHPOSE_CERTS:-./deploy/certs}/fusion-key.pem:/etc/depthpose/certs/client-key.pem:ro

x-tls-gateway: &tls-gateway
  environment:
    <<: *tls-environment
    # The gateway's HTTP API and WebSocket need this bearer token (its /health does not); no
    # default: `docker-compose up` refuses to start without it (see deploy/README.md).
    DEPTHPOSE_GATEWAY_TOKEN: ${DEPTHPOSE_GATEWAY_TOKEN:?the TLS variant needs DEPTHPOSE_GATEWAY_TOKEN, the gateway's bearer token (e.g. openssl rand -hex 32)}
  volumes:
    - ${DEPTHPOSE_CERTS:-./deploy/certs}/ca.pem:/etc/depthpose/certs/ca.pem:ro
    - ${DEPTHPOSE_CERTS:-./deploy/certs}/gateway.pem:/etc/depthpose/certs/client.pem:ro
    - ${DEPTHPOSE_CERTS:-./deploy/certs}/gateway-key.pem:/etc/depthpose/certs/client-key.pem:ro

services:
  router:
    command: ["-c", "/etc/depthpose/zenoh/router-acl.json5"]
    volumes:
      - ${DEPTHPOSE_CERTS:-./deploy/certs}/ca.pem:/etc/depthpose/certs/ca.pem:ro
      - ${DEPTHPOSE_CERTS:-./deploy/certs}/router.pem:/etc/depthpose/certs/router.pem:ro
      - ${DEPTHPOSE_CERTS:-./deploy/certs}/router-key.pem:/etc/depthpose/certs/router-key.pem:ro

  gateway: *tls-gateway

  capture-cam0: *tls-capture
  features-cam0: *tls-features
  lookup-cam0: *tls-lookup
  fusion-cam0: *tls-fusion

  capture-cam1: *tls-capture
  features-cam1: *tls-features
  lookup-cam1: *tls-lookup
  fusion-cam1: *tls-fusion

  capture-cam2: *tls-capture
  features-cam2: *tls-features
  lookup-cam2: *tls-lookup
  fusion-cam2: *tls-fusion

  capture-cam3: *tls-capture
  features-cam3: *tls-features
  lookup-cam3: *tls-lookup
  fusion-cam3: *tls-fusion
