"""The gateway as a process, over real HTTP and WebSocket connections, fed by real zenoh
publishers of the test (through a router on a free loopback port)."""

from __future__ import annotations

import dataclasses
import json
import types

import numpy as np
import pytest
from gateway_harness import (
    frame_message,
    jitter_m,
    metrics_message,
    noisy_still_pose,
    pose_message,
    start_network_and_gateway,
    stop,
)
from prometheus_client.parser import text_string_to_metric_families
from service_harness import wait_until
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect as ws_connect

from depthpose import bus
from depthpose.client import PoseSmoother, SkeletonPose
from depthpose.messages import MAX_TRACKED_PEOPLE, REASONS, SCHEMA_VERSION, PersonEvent, PersonInView, encode
from depthpose.skeleton import JOINT_NAMES
from depthpose.smoothing import OneEuroSettings

#: How long a message may take from the test's publisher to the gateway's answers (s).
ARRIVAL_S = 10.0
#: Poses sent in a burst to the WebSocket test: fewer than the gateway's queue (64), so none drops.
BURST = 40


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    parts = start_network_and_gateway(tmp_path_factory.mktemp("gateway-logs"))
    processes, network, gateway, publishers, tokens = parts
    yield types.SimpleNamespace(
        processes=processes, network=network, gateway=gateway, publishers=publishers, tokens=tokens
    )
    stop(*parts)
    assert "Traceback" not in processes.log("gateway")  # no request, message or shutdown failed


def wait_for_seq(gateway, camera: str, seq: int):
    def arrived():
        r = gateway.get(f"/api/v1/cameras/{camera}/pose")
        return r if r.status_code == 200 and r.json()["seq"] == seq else None

    return wait_until(arrived, ARRIVAL_S, f"pose {seq} of {camera} at the gateway")


def test_health_follows_the_services_liveliness(system):
    gw, tokens = system.gateway, system.tokens
    r = gw.get("/health")
    assert r.status_code == 503
    body = r.json()
    assert body["status"] == "unavailable" and body["zenoh"] == "connected"
    assert body["cameras"] == [
        {
            "camera": "gw",
            "alive": {},
            "missing": ["capture", "features", "lookup", "fusion"],
            "unhealthy": {},
            "starting": {},
        }
    ]
    assert any("gateway" == i["service"] and i["camera"] is None for i in body["instances"])
    instances = {s: tokens.up(s, "gw") for s in ("capture", "features", "lookup", "fusion")}
    r = wait_until(lambda: (r := gw.get("/health")).status_code == 200 and r, ARRIVAL_S, "health 200")
    assert r.json()["problems"] == [] and r.json()["cameras"][0]["missing"] == []
    tokens.down("lookup", instances.pop("lookup"))
    r = wait_until(lambda: (r := gw.get("/health")).status_code == 503 and r, ARRIVAL_S, "health 503")
    assert r.json()["cameras"][0]["missing"] == ["lookup"]
    assert r.json()["problems"] == ["camera gw: no live lookup service"]
    # A second camera with one live service must have them all too.
    other = tokens.up("features", "gw2")
    r = wait_until(lambda: (r := gw.get("/health")) and len(r.json()["cameras"]) == 2 and r, ARRIVAL_S, "gw2")
    assert r.json()["cameras"][1] == {
        "camera": "gw2",
        "alive": {"features": 1},
        "missing": ["capture", "lookup", "fusion"],
        "unhealthy": {},
        "starting": {},
    }
    tokens.down("features", other)
    tokens.up("lookup", "gw")
    wait_until(lambda: gw.get("/health").status_code == 200, ARRIVAL_S, "health 200 again")
    up = next(f for f in text_string_to_metric_families(gw.get("/metrics").text) if f.name == "depthpose_up")
    assert up.type == "gauge" and [s.value for s in up.samples] == [1.0]
    # A live instance that reports a problem in its metrics (capture: a stalled camera) makes it 503.
    stalled = dataclasses.replace(
        metrics_message("gw", "capture", instances["capture"], published=10, uptime_s=5.0),
        problems=("no frame from the source for 2.3 s",),
    )
    system.publishers.metrics(stalled)
    r = wait_until(lambda: (r := gw.get("/health")).status_code == 503 and r, ARRIVAL_S, "health 503 (stalled)")
    assert r.json()["problems"] == ["camera gw: capture: no frame from the source for 2.3 s"]
    assert r.json()["cameras"][0]["unhealthy"] == {f"capture/{instances['capture']}": list(stalled.problems)}
    assert 'depthpose_camera_healthy{camera="gw"} 0' in gw.get("/metrics").text
    system.publishers.metrics(dataclasses.replace(stalled, problems=(), uptime_s=6.0))
    wait_until(lambda: gw.get("/health").status_code == 200, ARRIVAL_S, "health 200 after the stall")
    assert 'depthpose_camera_healthy{camera="gw"} 1' in gw.get("/metrics").text
    # A live instance before its first output (compiling its kernels) makes it 503 "starting".
    cold = dataclasses.replace(
        metrics_message("gw", "fusion", instances["fusion"], published=0, uptime_s=3.0),
        starting="no output yet after 3 s: the first frame runs the kernels",
    )
    system.publishers.metrics(cold)
    r = wait_until(lambda: (r := gw.get("/health")).status_code == 503 and r, ARRIVAL_S, "health 503 (starting)")
    assert r.json()["status"] == "starting"
    assert r.json()["problems"] == [f"camera gw: fusion starting ({cold.starting})"]
    assert r.json()["cameras"][0]["starting"] == {f"fusion/{instances['fusion']}": cold.starting}
    assert 'depthpose_camera_healthy{camera="gw"} 0' in gw.get("/metrics").text
    system.publishers.metrics(metrics_message("gw", "fusion", instances["fusion"], published=1, uptime_s=4.0))
    wait_until(lambda: gw.get("/health").status_code == 200, ARRIVAL_S, "health 200 after the first output")
    assert gw.get("/api/v1/cameras/gw").json()["services"] == {"capture": 1, "features": 1, "fusion": 1, "lookup": 1}
    for service, instance in list(tokens.tokens):
        tokens.down(service, instance)


def test_pose_endpoint_unknown_camera_no_pose_yet_then_the_latest_pose(system):
    gw = system.gateway
    r = gw.get("/api/v1/cameras/nobody/pose")
    assert r.status_code == 404 and r.json()["detail"]["error"] == "unknown_camera"
    r = gw.get("/api/v1/cameras/gw/pose")  # the configured camera, before any pose
    assert r.status_code == 503 and r.headers["retry-after"] == "1"
    assert r.json()["detail"]["error"] == "no_pose_yet"
    for seq in range(3):
        system.publishers.pose(pose_message("gw", seq))
    r = wait_for_seq(gw, "gw", 2)
    sent = pose_message("gw", 2)
    pose = SkeletonPose.from_json(r.text)  # the client library's type reads it
    assert r.text == pose.to_json()  # and writes the same text
    assert pose == SkeletonPose.from_message(sent)
    body = r.json()
    assert [j["name"] for j in body["joints"]] == list(JOINT_NAMES)
    np.testing.assert_allclose([j["position"] for j in body["joints"]], sent.joints, rtol=0, atol=1e-12)
    assert body["joints"][JOINT_NAMES.index("HandLeft")]["state"] == "inferred"
    assert body["latency_ms"] == pytest.approx(12.2) and body["timings_ms"]["local_opt"] == pytest.approx(7.2)
    assert body["schema_version"] == SCHEMA_VERSION and body["stream"] == 7 and body["view_angle"] == 0.25

    system.publishers.pose(pose_message("gw", 3, has_person=False))
    body = wait_for_seq(gw, "gw", 3).json()
    assert body["has_person"] is False and body["view_angle"] is None and body["extrema"] == []
    assert all(j["position"] is None and j["state"] == "not_tracked" for j in body["joints"])
    cameras = gw.get("/api/v1/cameras").json()["cameras"]
    gw_info = next(c for c in cameras if c["camera"] == "gw")
    assert gw_info["poses"] >= 4 and gw_info["last_seq"] == 3 and gw_info["has_person"] is False


def test_websocket_pushes_every_pose_of_its_camera_in_order(system):
    gw, publishers = system.gateway, system.publishers
    for camera in ("ws1", "ws2"):  # known to the gateway before their first pose: services live
        system.tokens.up("fusion", camera)
        wait_until(lambda: gw.get(f"/api/v1/cameras/{camera}").status_code == 200, ARRIVAL_S, f"{camera} known")
    with (
        ws_connect(gw.ws_url("?camera=ws1")) as one,
        ws_connect(gw.ws_url("?camera=ws2")) as two,
        ws_connect(gw.ws_url()) as every,
    ):
        wait_until(
            lambda: gw.get("/api/v1/metrics").json()["gateway"]["websocket_clients"] == 3,
            ARRIVAL_S,
            "three WebSocket clients",
        )
        for seq in range(BURST):
            publishers.pose(pose_message("ws1", seq))
        publishers.pose(pose_message("ws2", 0))
        got = [json.loads(one.recv(timeout=ARRIVAL_S)) for _ in range(BURST)]
        assert [p["seq"] for p in got] == list(range(BURST)) and {p["camera"] for p in got} == {"ws1"}
        assert SkeletonPose.from_dict(got[5]) == SkeletonPose.from_message(pose_message("ws1", 5))
        assert json.loads(two.recv(timeout=ARRIVAL_S))["camera"] == "ws2"  # nothing of ws1 before it
        cameras = [json.loads(every.recv(timeout=ARRIVAL_S))["camera"] for _ in range(BURST + 1)]
        assert cameras.count("ws1") == BURST and cameras.count("ws2") == 1
    wait_until(
        lambda: gw.get("/api/v1/metrics").json()["gateway"]["websocket_clients"] == 0, ARRIVAL_S, "the clients gone"
    )
    assert gw.get("/api/v1/metrics").json()["gateway"]["websocket_dropped"] == 0


def test_bad_input_gets_4xx_never_500(system):
    gw = system.gateway
    bad = [
        "/api/v1/cameras/" + "a" * 65 + "/pose",
        "/api/v1/cameras/a%20b/pose",
        "/api/v1/cameras/%C3%A9/pose",
        "/api/v1/cameras/a.b",
        "/api/v1/cameras/%00/depth.png",
        "/api/v1/cameras/x/pose/extra",
        "/api/v1/cameras//pose",
        "/static/../service.py",
        "/static/%2e%2e/service.py",
        "/nothing",
        "/ws/pose?camera=bad%20id",
    ]
    statuses = {path: gw.get(path).status_code for path in bad}
    assert {p: s for p, s in statuses.items() if not 400 <= s < 500} == {}
    assert statuses["/api/v1/cameras/a%20b/pose"] == 422
    assert gw.get("/api/v1/cameras/a%20b/pose").json()["detail"][0]["loc"] == ["path", "camera"]
    for method in ("post", "put", "delete", "patch"):  # read-only
        assert getattr(gw.http, method)("/api/v1/cameras").status_code == 405
    for query in ("?camera=bad%20id", "?camera=" + "x" * 65):
        with pytest.raises(InvalidStatus) as excinfo:
            ws_connect(gw.ws_url(query), open_timeout=ARRIVAL_S).close()
        assert 400 <= excinfo.value.response.status_code < 500
    assert gw.get("/health").status_code in (200, 503)  # still serving


def test_invalid_messages_are_counted_and_ignored(system):
    gw, publishers = system.gateway, system.publishers
    publishers.put(bus.pose_key("junk"), b"\x00not msgpack")
    publishers.put(bus.metrics_key("junk", "features", "junk.test.1"), b"\x93\x01\x02")
    publishers.put(bus.frame_key("junk"), b"\xc1")
    publishers.put("depthpose/not.an.id/frame", encode(frame_message("junk", 0)))  # a key no camera has
    publishers.put(bus.pose_key("junk"), encode(pose_message("not.an.id", 0)))  # nor a message
    publishers.pose(pose_message("junk", 0))
    wait_for_seq(gw, "junk", 0)
    assert gw.get("/api/v1/cameras/junk/depth.png").status_code == 503  # the frame was not a frame
    rejected = gw.get("/api/v1/metrics").json()["gateway"]["rejected"]
    assert rejected == {"pose": 2, "metrics": 1, "frame": 2}
    assert "not.an.id" not in {c["camera"] for c in gw.get("/api/v1/cameras").json()["cameras"]}
    assert gw.get("/api/v1/cameras/junk/pose").json()["seq"] == 0


def test_metrics_per_stage_from_metrics_messages_and_pose_timings(system):
    gw, publishers, camera = system.gateway, system.publishers, "met"
    for published, uptime in ((100, 10.0), (130, 11.0)):
        publishers.metrics(
            metrics_message(
                camera,
                "features",
                f"{camera}.test.1",
                published=published,
                uptime_s=uptime,
                dropped=3,
                rejected={"schema": 2, "array": 1},
            )
        )
    publishers.metrics(metrics_message(camera, "features", f"{camera}.test.2", published=50, uptime_s=5.0))
    n = 20
    for seq in range(n):
        publishers.pose(pose_message(camera, seq, has_person=seq % 5 != 4))
    wait_for_seq(gw, camera, n - 1)

    def report():
        found = [c for c in gw.get("/api/v1/metrics").json()["cameras"] if c["camera"] == camera]
        return found[0] if found and found[0]["stages"][1]["frames"] == 180 else None

    metrics = wait_until(report, ARRIVAL_S, "both features instances' metrics")
    assert [s["service"] for s in metrics["stages"]] == ["capture", "features", "lookup", "fusion"]
    features = metrics["stages"][1]
    assert features["reporting"] == 2 and features["fps"] == pytest.approx(30.0 + 10.0)
    assert features["dropped"] == 3 and features["received"] == {"frame": 183}
    assert features["rejected"] == 3 and features["rejected_by_reason"] == {"array": 1, "schema": 2}
    assert features["reported_timings_ms"] == {"features": {"n": 10.0, "p50": 3.0, "p99": 5.0}}
    # Processing times: features on every pose, lookup and fusion only with a person.
    sent = [pose_message(camera, s, has_person=s % 5 != 4) for s in range(n)]
    expected = {
        "features": [p.timings_ms["prep"] + p.timings_ms["extrema"] for p in sent],
        "lookup": [p.timings_ms["lookup"] for p in sent if p.has_person],
        "fusion": [p.timings_ms["local_opt"] + p.timings_ms["voting"] for p in sent if p.has_person],
    }
    for stage in metrics["stages"][1:]:
        values = expected[stage["service"]]
        want = np.percentile(values, (50, 95, 99))
        got = stage["latency_ms"]
        assert got["n"] == len(values)
        np.testing.assert_allclose([got["p50"], got["p95"], got["p99"]], want, rtol=1e-12)
    assert metrics["stages"][0]["latency_ms"] is None and metrics["stages"][0]["reporting"] == 0
    np.testing.assert_allclose(
        [metrics["latency_ms"][k] for k in ("p50", "p95", "p99")],
        np.percentile([p.latency_ms for p in sent], (50, 95, 99)),
        rtol=1e-12,
    )
    assert metrics["poses"] == n

    # The Prometheus exposition holds the same numbers and parses.
    text = gw.get("/metrics")
    assert text.headers["content-type"].startswith("text/plain; version=0.0.4")
    families = {f.name: f for f in text_string_to_metric_families(text.text)}

    def sample(family, **labels):
        found = [s.value for s in families[family].samples if all(s.labels.get(k) == v for k, v in labels.items())]
        assert len(found) == 1, (family, labels, found)
        return found[0]

    assert families["depthpose_stage_published"].type == "counter"
    assert sample("depthpose_stage_published", camera=camera, service="features") == 180
    assert sample("depthpose_stage_fps", camera=camera, service="features") == pytest.approx(40.0)
    assert sample("depthpose_stage_rejected", camera=camera, service="features", reason="schema") == 2
    assert {
        s.labels["reason"] for s in families["depthpose_stage_rejected"].samples if s.labels["camera"] == camera
    } == set(REASONS)
    assert sample("depthpose_stage_latency_ms", camera=camera, service="fusion", quantile="0.95") == pytest.approx(
        metrics["stages"][3]["latency_ms"]["p95"]
    )
    assert sample("depthpose_poses", camera=camera) == n
    # Real histograms (prometheus-client's), observed as the poses arrived, in seconds.
    latency = families["depthpose_pose_latency_seconds"]
    assert latency.type == "histogram"
    assert sample("depthpose_pose_latency_seconds", camera=camera, le="+Inf") == n
    got_sum = [s.value for s in latency.samples if s.name.endswith("_sum") and s.labels["camera"] == camera]
    assert got_sum == [pytest.approx(sum(p.latency_ms for p in sent) / 1000.0)]
    stages = families["depthpose_stage_latency_seconds"]
    assert stages.type == "histogram"
    fusion_count = [
        s.value
        for s in stages.samples
        if s.name.endswith("_count") and s.labels == {"camera": camera, "service": "fusion"}
    ]
    assert fusion_count == [len(expected["fusion"])]
    # The windowed quantiles are summaries now (the same names and quantile samples as before).
    assert families["depthpose_stage_latency_ms"].type == "summary"
    assert families["depthpose_pose_latency_ms"].type == "summary"
    ms_count = [
        s.value
        for s in families["depthpose_pose_latency_ms"].samples
        if s.name.endswith("_count") and s.labels == {"camera": camera}
    ]
    assert ms_count == [n]
    # The gateway process's own numbers (prometheus-client's process collector).
    assert families["process_cpu_seconds"].type == "counter" and families["process_cpu_seconds"].samples[0].value > 0
    assert families["process_resident_memory_bytes"].samples[0].value > 10e6
    # A service instance that goes away takes its metrics with it.
    tokens = system.tokens
    instance = tokens.up("features", camera)
    publishers.metrics(metrics_message(camera, "features", instance, published=7, uptime_s=1.0))
    wait_until(lambda: report() is None, ARRIVAL_S, "the third instance's metrics")
    tokens.down("features", instance)
    wait_until(report, ARRIVAL_S, "the third instance's metrics gone")


def test_depth_png_is_the_latest_frame_colour_mapped(system):
    import cv2

    gw, camera = system.gateway, "depth"
    system.tokens.up("capture", camera)
    wait_until(lambda: gw.get(f"/api/v1/cameras/{camera}/depth.png").status_code == 503, ARRIVAL_S, "the camera")
    assert gw.get(f"/api/v1/cameras/{camera}/depth.png").json()["detail"]["error"] == "no_frame_yet"
    system.publishers.frame(frame_message(camera, 5))
    r = wait_until(
        lambda: (r := gw.get(f"/api/v1/cameras/{camera}/depth.png")).status_code == 200 and r,
        ARRIVAL_S,
        "the depth picture",
    )
    assert r.headers["content-type"] == "image/png" and r.headers["x-frame-seq"] == "5"
    picture = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    assert picture.shape == (60, 80, 3)
    assert (picture[:5, :5] == 0).all()  # no reading: black
    near, far = picture[30, 20].astype(int), picture[30, 70].astype(int)
    assert near[0] > near[2] and far[2] > far[0]  # near red, far blue
    info = gw.get(f"/api/v1/cameras/{camera}").json()["depth"]
    assert info["width"] == 80 and info["height"] == 60 and info["seq"] == 5 and info["age_s"] >= 0


def test_frames_on_ever_new_camera_ids_do_not_grow_the_gateway(system):
    from depthpose.services.gateway.state import MAX_CAMERAS

    gw = system.gateway
    system.tokens.up("capture", "kept")  # a camera with a live service is never forgotten

    def listed():
        return [c["camera"] for c in gw.get("/api/v1/cameras").json()["cameras"]]

    wait_until(lambda: "kept" in listed(), ARRIVAL_S, "the live camera")
    before = gw.get("/api/v1/metrics").json()["gateway"]["cameras_forgotten"]
    flood = [f"flood{k}" for k in range(MAX_CAMERAS + 10)]
    for k, camera in enumerate(flood):
        system.publishers.frame(frame_message(camera, k))
    wait_until(
        lambda: (
            gw.get(f"/api/v1/cameras/{flood[-1]}").status_code == 200
            and gw.get(f"/api/v1/cameras/{flood[-1]}").json()["depth"] is not None
        ),
        ARRIVAL_S,
        "the last flooding frame",
    )
    cameras = listed()
    assert "kept" in cameras and flood[-1] in cameras
    assert sum(c.startswith("flood") for c in cameras) < MAX_CAMERAS
    assert gw.get("/api/v1/metrics").json()["gateway"]["cameras_forgotten"] >= before + 10
    assert "depthpose_gateway_cameras_forgotten_total" in gw.get("/metrics").text


def test_errors_do_not_echo_large_inputs(system):
    gw = system.gateway
    huge = "c" * 8192
    for path in (f"/api/v1/cameras/{huge}/pose", f"/api/v1/cameras/{huge}", f"/api/v1/cameras/{huge}/depth.png"):
        r = gw.get(path)
        assert r.status_code == 422 and len(r.content) < 1000, (path, len(r.content))
        (error,) = r.json()["detail"]
        assert error["loc"] == ["path", "camera"] and error["input"].endswith("... (8192 characters)")
    with pytest.raises(InvalidStatus) as refused:  # the WebSocket (request line <= 8 kB): the same 422, as short
        ws_connect(gw.ws_url(f"?camera={huge[:4096]}"), open_timeout=ARRIVAL_S)
    assert refused.value.response.status_code == 422 and len(refused.value.response.body) < 1000
    assert json.loads(refused.value.response.body)["detail"][0]["loc"] == ["query", "camera"]


def test_websocket_for_an_unknown_camera_is_refused_like_http(system):
    gw = system.gateway
    http = gw.get("/api/v1/cameras/nope/pose")
    assert http.status_code == 404
    with pytest.raises(InvalidStatus) as refused:
        ws_connect(gw.ws_url("?camera=nope"), open_timeout=ARRIVAL_S)
    assert refused.value.response.status_code == 404
    assert json.loads(refused.value.response.body) == http.json()  # the same answer, reason included
    assert http.json()["detail"]["error"] == "unknown_camera" and "no camera 'nope'" in http.json()["detail"]["message"]
    with ws_connect(gw.ws_url("?camera=gw"), open_timeout=ARRIVAL_S):  # the configured camera: known
        pass


def test_websocket_from_another_web_page_is_refused(system):
    from depthpose.services.gateway.routers.stream import origin_allowed

    gw = system.gateway
    host = gw.ws_url().split("/")[2]  # 127.0.0.1:PORT
    before = gw.get("/api/v1/metrics").json()["gateway"]["rejected"].get("websocket_origin", 0)
    with pytest.raises(InvalidStatus) as refused:  # a page elsewhere, open in the user's browser
        ws_connect(gw.ws_url(), origin="http://evil.example")
    assert refused.value.response.status_code == 403
    with ws_connect(gw.ws_url(), origin=f"http://{host}"):  # the gateway's own viewer
        pass
    with ws_connect(gw.ws_url()):  # not a browser: no Origin
        pass
    rejected = gw.get("/api/v1/metrics").json()["gateway"]["rejected"]
    assert rejected["websocket_origin"] == before + 1
    assert origin_allowed("http://game.example:8080", host, ("http://game.example:8080/",))
    assert origin_allowed("http://anything.example", host, ("*",))
    assert not origin_allowed("http://127.0.0.1:1", host, ())


def test_openapi_documents_every_route_and_the_viewer_is_served(system):
    gw = system.gateway
    schema = gw.get("/openapi.json").json()
    assert {
        "/api/v1/cameras",
        "/api/v1/cameras/{camera}",
        "/api/v1/cameras/{camera}/pose",
        "/api/v1/cameras/{camera}/depth.png",
        "/api/v1/metrics",
        "/metrics",
        "/health",
        "/api/v1/skeleton",
    } <= set(schema["paths"])
    pose_responses = schema["paths"]["/api/v1/cameras/{camera}/pose"]["get"]["responses"]
    assert {"200", "404", "422", "503"} <= set(pose_responses)
    ok = pose_responses["200"]["content"]["application/json"]["schema"]
    assert ok == {"$ref": "#/components/schemas/SkeletonPose"}  # the client's dataclass, documented by FastAPI
    pose_schema, joint_schema = (schema["components"]["schemas"][name] for name in ("SkeletonPose", "Joint"))
    assert pose_schema["additionalProperties"] is False and joint_schema["additionalProperties"] is False
    assert pose_schema["properties"]["joints"]["items"] == {"$ref": "#/components/schemas/Joint"}
    assert pose_schema["properties"]["view_angle"]["description"].startswith("smoothed viewing direction")
    assert "note" not in pose_schema["required"] and "camera" in pose_schema["required"]
    assert set(schema["paths"]) == {p for p, ops in schema["paths"].items() if set(ops) == {"get"}}  # read-only
    assert gw.get("/docs").status_code == 200
    page = gw.get("/")
    assert page.status_code == 200 and "/static/viewer.js" in page.text
    for name in ("viewer.js", "viewer.css"):
        assert gw.get(f"/static/{name}").status_code == 200
    skeleton = gw.get("/api/v1/skeleton").json()
    assert skeleton["joints"] == list(JOINT_NAMES) and len(skeleton["bones"]) == 19


def test_the_gateway_stops_cleanly_on_sigterm(system, tmp_path):
    from gateway_harness import Gateway

    extra = Gateway(system.processes, system.network, "--no-depth-preview", name="gateway-extra")
    assert extra.get("/api/v1/cameras/gw/depth.png").json()["detail"]["message"].endswith("without depth preview)")
    assert system.processes.stop("gateway-extra") == 0
    extra.close()
    wait_until(
        lambda: len(bus.alive_instances(system.network.session, "gateway")) == 1,
        ARRIVAL_S,
        "the second gateway's token gone",
    )
    assert "Traceback" not in system.processes.log("gateway-extra")


def test_the_pose_route_and_the_websocket_carry_the_orientations(system):
    """Schema 2 poses: every joint's orientation, local orientation, bone length and offset in
    the HTTP answer and the WebSocket message; their forward kinematics gives the positions."""
    from test_messages import _oriented_pose_message

    gw = system.gateway
    instance = system.tokens.up("fusion", "wsq")
    wait_until(lambda: gw.get("/api/v1/cameras/wsq").status_code == 200, ARRIVAL_S, "wsq known")
    sent = dataclasses.replace(_oriented_pose_message(), camera="wsq", seq=3)
    with ws_connect(gw.ws_url("?camera=wsq")) as ws:
        wait_until(
            lambda: gw.get("/api/v1/metrics").json()["gateway"]["websocket_clients"] >= 1, ARRIVAL_S, "the client"
        )
        system.publishers.pose(sent)
        pushed = json.loads(ws.recv(timeout=ARRIVAL_S))
    body = wait_for_seq(gw, "wsq", 3).json()
    assert body == pushed
    head = body["joints"][JOINT_NAMES.index("Head")]
    np.testing.assert_allclose(head["orientation"], sent.orientations.absolute[3], rtol=0, atol=1e-15)
    np.testing.assert_allclose(head["local_orientation"], sent.orientations.hierarchical[3], rtol=0, atol=1e-15)
    assert head["bone_length"] == pytest.approx(sent.orientations.bone_lengths[3])
    o = SkeletonPose.from_dict(body).orientations()
    np.testing.assert_allclose(o.joints(), [j["position"] for j in body["joints"]], atol=1e-9)
    system.tokens.down("fusion", instance)


def test_smoothing_on_request_in_the_pose_api_and_the_websocket(system):
    """?smooth=1 (the default One Euro filter) and ?smoothing=one-euro&min_cutoff=..&beta=.. on a
    running gateway: the answers are the client library's PoseSmoother over the same poses, a
    still person's joints jitter >= 3x less, the raw stream is unchanged, bad parameters are 422."""
    gw, publishers, camera = system.gateway, system.publishers, "smooth"
    n = 60  # fewer than the WebSocket queue (64): none drops
    custom = OneEuroSettings(min_cutoff=2.0, beta=0.0)
    custom_query = "smoothing=one-euro&min_cutoff=2&beta=0"
    sent = [SkeletonPose.from_message(noisy_still_pose(camera, seq)) for seq in range(n + 1)]
    publishers.pose(noisy_still_pose(camera, 0))
    wait_for_seq(gw, camera, 0)
    path = f"/api/v1/cameras/{camera}/pose"
    # The first request of a setting starts its stream at the newest pose (the filter's first output).
    assert gw.get(f"{path}?smooth=1").text == sent[0].to_json()
    assert gw.get(f"{path}?{custom_query}").text == sent[0].to_json()
    with (
        ws_connect(gw.ws_url(f"?camera={camera}")) as raw_ws,
        ws_connect(gw.ws_url(f"?camera={camera}&smooth=1")) as smooth_ws,
        ws_connect(gw.ws_url(f"?camera={camera}&{custom_query}")) as custom_ws,
    ):
        for seq in range(1, n + 1):
            publishers.pose(noisy_still_pose(camera, seq))
        raw = [raw_ws.recv(timeout=ARRIVAL_S) for _ in range(n)]
        smooth = [smooth_ws.recv(timeout=ARRIVAL_S) for _ in range(n)]
        customised = [custom_ws.recv(timeout=ARRIVAL_S) for _ in range(n)]
    assert raw == [p.to_json() for p in sent[1:]]  # the raw stream as it was
    for texts, settings in ((smooth, OneEuroSettings()), (customised, custom)):
        local = PoseSmoother(settings)  # the WebSocket's own filter starts at its first pose
        assert texts == [local(p).to_json() for p in sent[1:]]
    positions = {
        name: np.stack([SkeletonPose.from_json(t).positions() for t in texts])
        for name, texts in (("raw", raw), ("smooth", smooth))
    }
    ratio = jitter_m(positions["raw"][15:]) / jitter_m(positions["smooth"][15:])
    assert ratio >= 3.0, ratio
    # The pose route's streams saw every pose since their first request.
    wait_for_seq(gw, camera, n)
    for query, settings in (("smooth=1", OneEuroSettings()), (custom_query, custom)):
        local = PoseSmoother(settings)
        expected = [local(p) for p in sent][-1]
        r = wait_until(lambda: (r := gw.get(f"{path}?{query}")).json()["seq"] == n and r, ARRIVAL_S, query)
        assert r.text == expected.to_json()
    assert gw.get(f"{path}?smoothing=off&beta=3").text == sent[n].to_json()
    assert gw.get(path).text == sent[n].to_json()
    for bad in ("min_cutoff=-1", "beta=-2", "d_cutoff=0", "smoothing=kalman", "min_cutoff=nan", "smooth=maybe"):
        r = gw.get(f"{path}?{bad}")
        assert r.status_code == 422, bad
        with pytest.raises(InvalidStatus) as refused:
            ws_connect(gw.ws_url(f"?camera={camera}&{bad}"))
        assert refused.value.response.status_code == 422, bad


def test_each_app_has_a_prometheus_registry_of_its_own():
    """Two gateways in one process (as FastAPI test clients would be) neither collide in
    prometheus-client's registry nor share their numbers."""
    from prometheus_client import generate_latest

    from depthpose.services.gateway.routers.metrics import PrometheusMetrics
    from depthpose.services.gateway.state import GatewayState

    settings = bus.BusSettings(connect=("tcp/127.0.0.1:9",))
    one, two = (PrometheusMetrics(GatewayState(settings, camera="reg")) for _ in range(2))
    for seq in range(3):
        one.observe(SkeletonPose.from_message(pose_message("reg", seq)))

    def pose_count(metrics) -> list[float]:
        families = text_string_to_metric_families(generate_latest(metrics.registry).decode())
        latency = next(f for f in families if f.name == "depthpose_pose_latency_seconds")
        return [s.value for s in latency.samples if s.name.endswith("_count")]

    assert pose_count(one) == [3.0] and pose_count(two) == []


def test_poses_on_ever_new_camera_ids_grow_neither_the_histograms_nor_the_smoothed_streams():
    from prometheus_client import generate_latest

    from depthpose.services.gateway.routers.metrics import PrometheusMetrics
    from depthpose.services.gateway.smoothing import SmoothedPoses
    from depthpose.services.gateway.state import MAX_CAMERAS, GatewayState

    state = GatewayState(bus.BusSettings(connect=("tcp/127.0.0.1:9",)), camera="c0")
    metrics, smoothed = PrometheusMetrics(state), SmoothedPoses()
    state.pose_observers += [metrics.observe, smoothed.observe]
    first = SkeletonPose.from_message(noisy_still_pose("c0", 0))
    smoothed.latest(OneEuroSettings(), first)  # a smoothed stream is asked for
    for k in range(10 * MAX_CAMERAS):  # as the zenoh callback hands them over
        state._on_pose(SkeletonPose.from_message(noisy_still_pose(f"c{k}", 1)))
    families = text_string_to_metric_families(generate_latest(metrics.registry).decode())
    latency = next(f for f in families if f.name == "depthpose_pose_latency_seconds")
    cameras = {s.labels["camera"] for s in latency.samples}
    assert len(cameras) <= MAX_CAMERAS + 1 and f"c{10 * MAX_CAMERAS - 1}" in cameras
    ((_, latest, _),) = smoothed._streams.values()
    assert len(latest) == MAX_CAMERAS * MAX_TRACKED_PEOPLE  # (camera, person) pairs


def test_metrics_reports_on_ever_new_camera_ids_are_bounded_and_a_live_instance_is_kept():
    """Metrics messages of instances without a liveliness token (ever new camera ids) keep at most
    MAX_CAMERAS reports, the oldest going first; a live instance's report stays."""
    from depthpose.messages import MetricsMessage
    from depthpose.services.gateway.state import MAX_CAMERAS, GatewayState

    state = GatewayState(bus.BusSettings(connect=("tcp/127.0.0.1:9",)), camera="c0")

    def report(camera: str, instance: str) -> types.SimpleNamespace:
        message = MetricsMessage(
            service="features",
            instance=instance,
            camera=camera,
            pid=1,
            uptime_s=1.0,
            counters={"published": 1},
            rejected={},
            timings_ms={},
        )
        payload = types.SimpleNamespace(to_bytes=lambda: encode(message))
        return types.SimpleNamespace(payload=payload, key_expr=bus.metrics_key(camera, "features", instance))

    state._alive.add(("features", "c0.host.1"))  # as its liveliness token would
    state._on_metrics(report("c0", "c0.host.1"))
    for k in range(10 * MAX_CAMERAS):
        state._on_metrics(report(f"x{k}", f"x{k}.host.1"))
    cameras = state.cameras()
    assert "c0" in cameras and f"x{10 * MAX_CAMERAS - 1}" in cameras and "x0" not in cameras
    assert len(state._reported) == MAX_CAMERAS + 1 and ("c0", "features", "c0.host.1") in state._reported
    assert state._forgotten == 9 * MAX_CAMERAS


def two_people_frame(camera: str, seq: int, *, second: bool = True, events=()) -> list:
    """The pose messages of a frame with person 4 (tracked, nearest), person 2 (tracked, 0.8 m to
    the camera's left; left out with ``second=False``) and person 9 (detected)."""
    people = (
        PersonInView(4, "tracked", (0.0, 0.0, 3.0)),
        *((PersonInView(2, "tracked", (0.8, 0.0, 3.4)),) if second else ()),
        PersonInView(9, "detected", (-1.5, 0.0, 4.5)),
    )
    frame = [pose_message(camera, seq, person=4, people=people)]
    if second:
        frame.append(pose_message(camera, seq, person=2, people=people, offset_m=0.8))
    return [dataclasses.replace(m, events=tuple(events)) for m in frame]


def test_two_people_each_served_listed_streamed_and_counted(system):
    gw, publishers = system.gateway, system.publishers
    system.tokens.up("fusion", "duo")
    wait_until(lambda: gw.get("/api/v1/cameras/duo").status_code == 200, ARRIVAL_S, "duo known")
    with ws_connect(gw.ws_url("?camera=duo")) as every, ws_connect(gw.ws_url("?camera=duo&person=2")) as second:
        wait_until(
            lambda: gw.get("/api/v1/metrics").json()["gateway"]["websocket_clients"] == 2, ARRIVAL_S, "two clients"
        )
        appeared = [PersonEvent("appeared", 4), PersonEvent("appeared", 2), PersonEvent("tracked", 4)]
        for seq in range(3):
            for message in two_people_frame("duo", seq, events=appeared if seq == 0 else ()):
                publishers.pose(message)
        got = [json.loads(every.recv(timeout=ARRIVAL_S)) for _ in range(6)]
        assert [(p["seq"], p["person"]) for p in got] == [(0, 4), (0, 2), (1, 4), (1, 2), (2, 4), (2, 2)]
        assert [p["id"] for p in got[0]["people"]] == [4, 2, 9] and got[0]["events"][0] == {
            "kind": "appeared",
            "person": 4,
        }
        only = [json.loads(second.recv(timeout=ARRIVAL_S)) for _ in range(3)]
        assert {p["person"] for p in only} == {2}
    wait_for_seq(gw, "duo", 2)
    main = gw.get("/api/v1/cameras/duo/pose").json()
    assert main["person"] == 4  # the camera's pose: its nearest tracked person
    two = gw.get("/api/v1/cameras/duo/people/2/pose").json()
    assert two["person"] == 2 and two["seq"] == 2
    np.testing.assert_allclose(
        [j["position"][0] for j in two["joints"]], [j["position"][0] + 0.8 for j in main["joints"]], atol=1e-9
    )
    people = gw.get("/api/v1/cameras/duo/people").json()
    assert [(p["id"], p["state"], p["has_pose"]) for p in people["people"]] == [
        (4, "tracked", True),
        (2, "tracked", True),
        (9, "detected", False),
    ]
    assert [(e["seq"], e["kind"], e["person"]) for e in people["events"]] == [
        (0, "appeared", 4),
        (0, "appeared", 2),
        (0, "tracked", 4),
    ]  # once, though both poses of frame 0 carried them
    info = gw.get("/api/v1/cameras/duo").json()
    assert (info["people_tracked"], info["people_detected"]) == (2, 1)
    prometheus = gw.get("/metrics").text
    assert 'depthpose_people{camera="duo",state="tracked"} 2.0' in prometheus
    assert 'depthpose_people{camera="duo",state="detected"} 1.0' in prometheus
    # Person 2 is no longer tracked: their pose is no longer served, the camera's stays.
    for message in two_people_frame("duo", 3, second=False, events=[PersonEvent("lost", 2)]):
        publishers.pose(message)
    wait_for_seq(gw, "duo", 3)
    r = gw.get("/api/v1/cameras/duo/people/2/pose")
    assert r.status_code == 404 and r.json()["detail"]["error"] == "unknown_person"
    assert "tracked: 4" in r.json()["detail"]["message"]
    assert gw.get("/api/v1/cameras/duo/people/0/pose").status_code == 422
    for bad in ("-1", "two"):  # a WebSocket for no person id: refused at its handshake, as HTTP's 422
        with pytest.raises(InvalidStatus) as refused:
            ws_connect(gw.ws_url(f"?camera=duo&person={bad}"))
        assert refused.value.response.status_code == 422
    assert gw.get("/api/v1/cameras/duo/people").json()["events"][-1] == {"seq": 3, "kind": "lost", "person": 2}
