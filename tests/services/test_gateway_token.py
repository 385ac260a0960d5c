"""The gateway's optional bearer token, over real HTTP and WebSocket connections to a gateway
process: 401 without it or with a wrong one (counted), the routes that stay open, both ways of
presenting it, and the environment variable."""

from __future__ import annotations

import json
import types

import pytest
from gateway_harness import Gateway, start_network_and_gateway, stop
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect as ws_connect

TOKEN = "s3cret-of-the-test"
OPEN_WAIT_S = 10.0


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    folder = tmp_path_factory.mktemp("gateway-token")
    token_file = folder / "token"
    token_file.write_text(TOKEN + "\n")
    parts = start_network_and_gateway(folder, "--token-file", str(token_file))
    processes, network, gateway, publishers, tokens = parts
    yield types.SimpleNamespace(processes=processes, network=network, gateway=gateway, tokens=tokens)
    stop(*parts)
    assert "Traceback" not in processes.log("gateway")


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def unauthorised(system) -> int:
    r = system.gateway.get("/api/v1/metrics", headers=bearer(TOKEN))
    return r.json()["gateway"]["rejected"].get("unauthorised", 0)


def test_http_needs_the_token_but_for_health_the_viewer_and_the_docs(system):
    gw = system.gateway
    before = unauthorised(system)
    for path in ("/api/v1/cameras", "/api/v1/cameras/gw/pose", "/api/v1/skeleton", "/api/v1/metrics", "/metrics"):
        for headers in ({}, bearer("wrong"), {"Authorization": f"Basic {TOKEN}"}):
            r = gw.get(path, headers=headers)
            assert r.status_code == 401, (path, headers, r.status_code)
            assert r.headers["www-authenticate"].startswith("Bearer")
            assert r.json()["detail"]["error"] == "unauthorised"
        assert gw.get(path, headers=bearer(TOKEN)).status_code in (200, 503), path  # 503: no pose yet
        assert gw.get(path, params={"token": TOKEN}).status_code in (200, 503), path
    assert "no token" in gw.get("/api/v1/cameras").json()["detail"]["message"]
    assert "a wrong token" in gw.get("/api/v1/cameras", headers=bearer("wrong")).json()["detail"]["message"]
    assert unauthorised(system) == before + 5 * 3 + 2  # every refusal counted
    for path in ("/health", "/", "/static/viewer.js", "/docs", "/openapi.json"):
        assert gw.get(path).status_code in (200, 503), path  # /health: 503 without services


def test_a_websocket_needs_the_token(system):
    gw = system.gateway
    before = unauthorised(system)
    for headers in (None, bearer("wrong")):
        with pytest.raises(InvalidStatus) as refused:
            ws_connect(gw.ws_url(), additional_headers=headers, open_timeout=OPEN_WAIT_S)
        assert refused.value.response.status_code == 401
        assert json.loads(refused.value.response.body)["detail"]["error"] == "unauthorised"
    with ws_connect(gw.ws_url(), additional_headers=bearer(TOKEN), open_timeout=OPEN_WAIT_S):
        pass
    with ws_connect(gw.ws_url(f"?token={TOKEN}&camera=gw"), open_timeout=OPEN_WAIT_S):  # as the viewer does
        pass
    assert unauthorised(system) == before + 2
    assert "depthpose_gateway_rejected_total" in gw.get("/metrics", headers=bearer(TOKEN)).text


def test_the_token_can_come_from_the_environment(system, monkeypatch):
    monkeypatch.setenv("DEPTHPOSE_GATEWAY_TOKEN", "from-the-environment")
    other = Gateway(system.processes, system.network, name="gateway-env")
    try:
        assert other.get("/api/v1/cameras").status_code == 401
        assert other.get("/api/v1/cameras", headers=bearer("from-the-environment")).status_code == 200
    finally:
        other.close()
        system.processes.stop("gateway-env")


def test_an_empty_token_file_is_one_line(system, tmp_path):
    empty = tmp_path / "empty"
    empty.write_text("\n")
    process = system.processes.start("gateway-empty", "service", "gateway", "--token-file", str(empty))
    assert process.wait(timeout=60) == 1
    log = system.processes.log("gateway-empty")
    assert f"depthpose: error: gateway: the token file {empty} is empty" in log and "Traceback" not in log
    system.processes.running.pop("gateway-empty")
