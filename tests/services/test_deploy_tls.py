"""Transport security: the pipeline over TLS with mutual authentication and access control.

The router runs ``deploy/zenoh/router-acl.json5`` and every service, the gateway included,
``client-tls.json5`` (as shipped, only the certificate paths and the endpoint changed) on
``tls/127.0.0.1``, with certificates that ``deploy/zenoh/make-certs.sh`` makes in a
temporary directory: poses reach a viewer and the gateway, a client whose certificate
another CA signed (or without one) is refused, and the access rules keep a viewer from
publishing poses.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
import zenoh
from service_harness import START_TIMEOUT_S, PoseCollector, Processes, free_port, wait_until

from depthpose import bus
from depthpose.services.supervisor import depthpose_argv

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
ZENOH_DIR = DEPLOY / "zenoh"
#: How long a refused client tries before zenoh gives up (ms): TLS on loopback takes ~5 ms.
REFUSED_TIMEOUT_MS = 2000
CAMERA = "sec"


def make_certs(folder: Path, *names: str, clients: str | None = None) -> Path:
    """The certificates of ``make-certs.sh`` in ``folder`` (router valid for ``names`` too)."""
    env = {**os.environ, **({"CLIENTS": clients} if clients is not None else {})}
    subprocess.run(
        ["bash", str(ZENOH_DIR / "make-certs.sh"), str(folder), *names], check=True, env=env, stdout=subprocess.DEVNULL
    )
    return folder


def zenoh_file(template: str, out: Path, **values) -> Path:
    """``deploy/zenoh/<template>`` as zenoh reads it, with ``values`` (zenoh config keys such
    as ``transport/link/tls/enable_mtls``) set, written as JSON to ``out``: the shipped file
    is what gets tested."""
    config = zenoh.Config.from_file(str(ZENOH_DIR / template))
    for key, value in values.items():
        config.insert_json5(key, json.dumps(value))
    out.write_text(str(config))
    return out


def client_file(certs: Path, identity: str, out_dir: Path, *, ca: Path | None = None) -> Path:
    tls = "transport/link/tls/"
    return zenoh_file(
        "client-tls.json5",
        out_dir / f"client-{identity}.json5",
        **{
            tls + "root_ca_certificate": str(ca or certs / "ca.pem"),
            tls + "connect_certificate": str(certs / f"{identity}.pem"),
            tls + "connect_private_key": str(certs / f"{identity}-key.pem"),
        },
    )


@pytest.fixture(scope="module")
def secure(tmp_path_factory, data_dir, small_db, clips):
    """A router with access control on tls/127.0.0.1 and the four services, each with its certificate."""
    folder = tmp_path_factory.mktemp("tls")
    certs = make_certs(folder / "certs")
    tls = "transport/link/tls/"
    router_cfg = zenoh_file(
        "router-acl.json5",
        folder / "router.json5",
        **{
            tls + "root_ca_certificate": str(certs / "ca.pem"),
            tls + "listen_certificate": str(certs / "router.pem"),
            tls + "listen_private_key": str(certs / "router-key.pem"),
        },
    )
    endpoint = f"tls/127.0.0.1:{free_port()}"
    gateway = free_port()
    processes = Processes(tmp_path_factory.mktemp("logs"), data_dir)
    extra = {
        "lookup": ["--db", str(small_db)],
        "fusion": [],
        "features": [],
        "gateway": ["--host", "127.0.0.1", "--port", str(gateway)],  # with the depth preview
        "capture": ["--recording", str(clips[0]), "--fps", "15", "--wait-for", "features", "fusion"],
    }
    try:
        processes.start(
            "router", "router", "--listen", endpoint, "--zenoh-config", str(router_cfg), "--no-shared-memory"
        )
        for service, args in extra.items():
            processes.start(
                service,
                "service",
                service,
                "--connect",
                endpoint,
                "--camera-id",
                CAMERA,
                "--no-shared-memory",
                "--zenoh-config",
                str(client_file(certs, service, folder)),
                *args,
            )
        yield {
            "endpoint": endpoint,
            "certs": certs,
            "folder": folder,
            "processes": processes,
            "gateway": f"http://127.0.0.1:{gateway}",
        }
    finally:
        processes.stop_all()


def open_client(secure, identity: str) -> zenoh.Session:
    return bus.open_session(
        bus.BusSettings(
            connect=(secure["endpoint"],),
            shared_memory=False,
            zenoh_config=client_file(secure["certs"], identity, secure["folder"]),
        )
    )


def refused(config_file: Path, endpoint: str) -> bool:
    """Whether a client with ``config_file`` fails to open a session with the router."""
    config = zenoh.Config.from_file(str(config_file))
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("connect/timeout_ms", str(REFUSED_TIMEOUT_MS))
    try:
        zenoh.open(config).close()
    except zenoh.ZError:
        return True
    return False


def test_poses_reach_a_viewer_over_tls_with_access_control(secure):
    with open_client(secure, "viewer") as session, PoseCollector(session, CAMERA) as poses:
        # Database hypotheses too: lookup's subscriptions and fusion's wait for it pass the rules.
        poses.wait_for(
            lambda ps: sum(p.has_person and not p.local_only for p in ps) >= 5,
            START_TIMEOUT_S,
            "five poses with a database hypothesis",
        )
        alive = {service for service, _ in bus.alive_instances(session, camera=CAMERA)}
    assert alive == {"capture", "features", "lookup", "fusion"}
    for service in alive:
        assert "rejected" not in secure["processes"].log(service)


def get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=10) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()
    except (urllib.error.URLError, OSError):
        return 0, b""  # not listening yet


def test_the_gateway_gets_poses_frames_metrics_and_tokens_through_the_access_rules(secure):
    base = secure["gateway"]
    wait_until(lambda: get(f"{base}/health")[0] == 200, START_TIMEOUT_S, "the gateway's health", poll_s=0.5)
    assert get(f"{base}/api/v1/cameras/{CAMERA}/pose")[0] == 200
    wait_until(lambda: get(f"{base}/api/v1/cameras/{CAMERA}/depth.png")[0] == 200, 10.0, "a depth frame")

    def reporting() -> dict[str, int]:
        cameras = json.loads(get(f"{base}/api/v1/metrics")[1])["cameras"]
        return {s["service"]: s["reporting"] for c in cameras if c["camera"] == CAMERA for s in c["stages"]}

    wait_until(
        lambda: all(reporting().get(s) for s in ("capture", "features", "lookup", "fusion")),
        10.0,
        "every stage's metrics",
    )


def test_the_health_check_passes_over_tls_for_live_services_only(secure):
    certs_cfg = client_file(secure["certs"], "features", secure["folder"])

    def health(*args: str) -> int:
        argv = depthpose_argv("health", *args, "--connect", secure["endpoint"], "--zenoh-config", str(certs_cfg))
        return subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=60).returncode

    assert health("capture", "features", "lookup", "fusion", "--camera-id", CAMERA, "--this-host") == 0
    assert health("features", "--camera-id", "nocamera") == 1


def test_a_client_without_the_right_certificate_is_refused(secure, tmp_path):
    endpoint = secure["endpoint"]
    right = client_file(secure["certs"], "viewer", tmp_path)
    assert not refused(right, endpoint)  # the control: the same file, signed by our CA
    other = make_certs(tmp_path / "other", clients="viewer")  # a look-alike CA with the same names
    assert refused(client_file(other, "viewer", tmp_path / "other"), endpoint)
    no_certificate = zenoh_file(
        "client-tls.json5",
        tmp_path / "anonymous.json5",
        **{
            "transport/link/tls/root_ca_certificate": str(secure["certs"] / "ca.pem"),
            "transport/link/tls/enable_mtls": False,
            "transport/link/tls/connect_certificate": None,
            "transport/link/tls/connect_private_key": None,
        },
    )
    assert refused(no_certificate, endpoint)
    plain_tcp = "tcp/" + endpoint.split("/", 1)[1]  # the TLS port does not speak plain TCP
    assert refused(zenoh_file("client.json5", tmp_path / "plain.json5"), plain_tcp)


def test_access_control_keeps_a_viewer_from_publishing_poses(secure):
    with open_client(secure, "gateway") as watcher, PoseCollector(watcher, CAMERA) as poses:
        poses.wait_for(lambda ps: ps, START_TIMEOUT_S, "a pose")
        with open_client(secure, "viewer") as viewer:
            time.sleep(0.5)  # the router has the viewer's session
            viewer.put(bus.pose_key(CAMERA), b"not a pose")
            n = len(poses.poses)
            poses.wait_for(lambda ps: len(ps) >= n + 3, START_TIMEOUT_S, "poses after the viewer's")
        assert poses.rejected == 0  # denied at the router ...
        with open_client(secure, "fusion") as fusion:  # ... while fusion's identity may publish there
            time.sleep(0.5)
            fusion.put(bus.pose_key(CAMERA), b"not a pose")
            poses.wait_for(lambda ps: poses.rejected == 1, 10.0, "the fusion identity's message")
