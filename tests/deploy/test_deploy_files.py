"""The deployment files, checked without a Docker engine (none runs in CI).

``docker-compose config`` (Debian's docker-compose, in CI's APT_PACKAGES) parses and
interpolates ``docker-compose.yml`` alone and with ``deploy/docker-compose.tls.yml``; the
result is checked service by service, each container's command line going through
depthpose's own argument parser and configuration resolution (file, environment, flags) as
in the container.  ``deploy/Dockerfile`` is parsed for its stages, user and copies; the entry
point runs with a stand-in ``depthpose``.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import json
import os
import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml
import zenoh

from depthpose import bus
from depthpose.cli import build_parser
from depthpose.config import resolve_options
from depthpose.services import SERVICES

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"
COMPOSE = REPO / "docker-compose.yml"
TLS_OVERRIDE = DEPLOY / "docker-compose.tls.yml"
#: Where the image holds deploy/zenoh (a COPY of deploy/Dockerfile, checked below).
IMAGE_ZENOH_DIR = "/etc/depthpose/zenoh"
PIPELINE = ("capture", "features", "lookup", "fusion")
MAX_CAMERAS = 4


def compose_config(*files: Path, env: dict[str, str] | None = None) -> dict:
    """The configuration ``docker-compose config`` makes of ``files`` (as a dict)."""
    if shutil.which("docker-compose") is None:
        if os.environ.get("CI"):
            pytest.fail("docker-compose is missing (it is in .ci/run's APT_PACKAGES)")
        pytest.skip("docker-compose is not installed (apt-get install docker-compose)")
    argv = ["docker-compose", "--project-directory", str(REPO)]
    for path in files:
        argv += ["-f", str(path)]
    clean = {k: v for k, v in os.environ.items() if not k.startswith(("DEPTHPOSE_", "COMPOSE_"))}
    result = subprocess.run(
        [*argv, "config"], capture_output=True, text=True, cwd=REPO, env={**clean, **(env or {})}, timeout=60
    )
    assert result.returncode == 0, result.stderr
    return yaml.safe_load(result.stdout)


@pytest.fixture(scope="module")
def plain() -> dict:
    return compose_config(COMPOSE)


#: The gateway token the TLS variant is configured with in these tests.
TLS_TOKEN = "t0ken-of-the-test"


@pytest.fixture(scope="module")
def tls() -> dict:
    return compose_config(COMPOSE, TLS_OVERRIDE, env={"DEPTHPOSE_GATEWAY_TOKEN": TLS_TOKEN})


def depthpose_services(config: dict) -> dict[str, dict]:
    return {name: s for name, s in config["services"].items() if name != "router"}


def active(config: dict, profile: str | None) -> set[str]:
    """The services ``docker-compose --profile PROFILE up`` starts."""
    return {name for name, s in config["services"].items() if not s.get("profiles") or profile in s["profiles"]}


def ports(service: dict) -> list[tuple[str, int, int]]:
    """(host address, published port, container port) of each port of a service."""
    found = []
    for entry in service.get("ports", []):
        if isinstance(entry, dict):  # docker compose v2 prints the long syntax
            found.append((entry.get("host_ip", ""), int(entry["published"]), int(entry["target"])))
        else:  # docker-compose 1.x: [ADDRESS:]PUBLISHED:TARGET[/PROTO]
            *address, published, target = entry.split("/")[0].split(":")
            found.append((":".join(address), int(published), int(target)))
    return found


def mounts(service: dict) -> dict[str, str]:
    """Container path -> source (a volume name or a host path) of each mount of a service."""
    found = {}
    for entry in service.get("volumes", []):
        if isinstance(entry, dict):
            found[entry["target"]] = entry["source"]
        else:
            source, target = entry.split(":")[:2]
            found[target] = source
    return found


def image_path(path: str) -> Path:
    """The repository file the image holds at ``path`` (under /etc/depthpose/zenoh)."""
    assert path.startswith(IMAGE_ZENOH_DIR + "/"), path
    return DEPLOY / "zenoh" / path[len(IMAGE_ZENOH_DIR) + 1 :]


def resolved(service: dict) -> tuple[str, argparse.Namespace, argparse.Namespace]:
    """A container's command through depthpose's parser, and its options as the service sees
    them (the TOML file of DEPTHPOSE_CONFIG, the environment, then the flags)."""
    args = build_parser().parse_args(service["command"])
    assert args.command == "service", service["command"]
    module = importlib.import_module(SERVICES[args.service])
    environ = dict(service["environment"])
    environ["DEPTHPOSE_CONFIG"] = str(image_path(environ["DEPTHPOSE_CONFIG"]))
    explicit = {
        k: v for k, v in vars(args).items() if k not in ("func", "command", "service", "data", "verbose", "config")
    }
    ns = resolve_options(
        module.add_options,
        argparse.Namespace(**explicit),
        section=args.service,
        environ=environ,
        shared_options=bus.add_node_options,
        sections=(*SERVICES, "router"),
    )
    return args.service, args, ns


# ----------------------------------------------------------------------------- docker-compose.yml


def test_the_router_is_the_official_image_of_the_python_package_s_zenoh(plain):
    router = plain["services"]["router"]
    assert router["image"] == f"eclipse/zenoh:{importlib.metadata.version('eclipse-zenoh')}"
    config = router["command"][router["command"].index("-c") + 1]
    assert Path(mounts(router)[IMAGE_ZENOH_DIR]) == DEPLOY / "zenoh"
    loaded = json.loads(str(zenoh.Config.from_file(str(image_path(config)))))
    assert loaded["mode"] == "router"
    assert loaded["scouting"]["multicast"]["enabled"] is False and loaded["scouting"]["gossip"]["enabled"] is False
    port = loaded["listen"]["endpoints"][0].rsplit(":", 1)[1]
    assert [(address, target) for address, _, target in ports(router)] == [("127.0.0.1", int(port))]
    # (bound to loopback: not on the LAN by default)
    assert router["restart"] == "unless-stopped" and router["healthcheck"]["test"]


@pytest.mark.parametrize("variant", ["plain", "tls"])
def test_every_service_is_a_zenoh_client_of_the_router_by_its_service_name(variant, request):
    config = request.getfixturevalue(variant)
    scheme, zenoh_file = {"plain": ("tcp", "client.json5"), "tls": ("tls", "client-tls.json5")}[variant]
    services = depthpose_services(config)
    assert set(services) == {"gateway", *(f"{s}-cam{i}" for s in PIPELINE for i in range(MAX_CAMERAS))}
    for name, service in services.items():
        kind, _, ns = resolved(service)
        assert name.split("-")[0] == kind
        settings = bus.bus_settings(ns)
        assert settings.mode == "client" and settings.connect == (f"{scheme}/router:7447",), name
        assert settings.zenoh_config == Path(IMAGE_ZENOH_DIR) / zenoh_file and not settings.shared_memory
        loaded = json.loads(str(zenoh.Config.from_file(str(image_path(str(settings.zenoh_config))))))
        assert loaded["mode"] == "client" and loaded["connect"]["timeout_ms"] == -1  # waits for the router
        assert service["depends_on"]["router"]["condition"] == "service_started"
        assert service["restart"] == "unless-stopped" and service["init"] is True
        assert {"/data", "/cache"} <= set(mounts(service))


def test_health_checks_look_for_each_service_s_own_token(plain):
    for name, service in depthpose_services(plain).items():
        check = service["healthcheck"]
        assert check["test"][0] == "CMD"
        if name == "gateway":
            assert "http://127.0.0.1:8000/health" in check["test"][-1]
            continue
        args = build_parser().parse_args(check["test"][2:])  # after CMD, depthpose
        assert args.command == "health" and args.this_host
        assert args.services == [name.split("-")[0]]
        assert service["environment"]["DEPTHPOSE_CAMERA_ID"] == name.split("-")[1]


def test_the_gateway_is_published_on_loopback_unless_told_otherwise(plain):
    # In its container it listens on every interface (the published port reaches it); on the
    # host only 127.0.0.1 by default: it has no authentication.
    gateway = plain["services"]["gateway"]
    _, _, ns = resolved(gateway)
    assert ns.host == "0.0.0.0"
    assert ports(gateway) == [("127.0.0.1", 8000, ns.port)]
    other = compose_config(COMPOSE, env={"DEPTHPOSE_GATEWAY_PORT": "8080", "DEPTHPOSE_GATEWAY_ADDRESS": "0.0.0.0"})[
        "services"
    ]["gateway"]
    assert ports(other) == [("0.0.0.0", 8080, ns.port)]


@pytest.mark.parametrize("cameras", range(1, MAX_CAMERAS + 1))
def test_the_profile_sets_the_number_of_cameras(plain, cameras):
    profile = None if cameras == 1 else f"cameras-{cameras}"
    started = active(plain, profile) - {"router", "gateway"}
    ids = {f"cam{i}" for i in range(cameras)}
    assert started == {f"{s}-{c}" for s in PIPELINE for c in ids}
    per_camera: dict[str, list[str]] = {}
    for name in started:
        kind, _, ns = resolved(plain["services"][name])
        per_camera.setdefault(ns.camera_id, []).append(kind)
    assert {c: sorted(k) for c, k in per_camera.items()} == {c: sorted(PIPELINE) for c in ids}
    seeds = {resolved(plain["services"][f"capture-{c}"])[2].seed for c in ids}
    assert len(seeds) == cameras  # the simulated cameras differ


def test_the_tls_variant_runs_the_access_control_router_and_mounts_each_identity(tls):
    router = tls["services"]["router"]
    config = image_path(router["command"][router["command"].index("-c") + 1])
    assert config.name == "router-acl.json5"
    tls_keys = json.loads(str(zenoh.Config.from_file(str(config))))["transport"]["link"]["tls"]
    assert {tls_keys[k] for k in ("root_ca_certificate", "listen_certificate", "listen_private_key")} <= set(
        mounts(router)
    )
    client_tls = json.loads(str(zenoh.Config.from_file(str(DEPLOY / "zenoh" / "client-tls.json5"))))
    wanted = {
        client_tls["transport"]["link"]["tls"][k]
        for k in ("root_ca_certificate", "connect_certificate", "connect_private_key")
    }
    for name, service in depthpose_services(tls).items():
        mounted = mounts(service)
        assert wanted <= set(mounted), name
        assert Path(mounted["/etc/depthpose/certs/client.pem"]).name == f"{name.split('-')[0]}.pem"  # its own


def test_the_tls_variant_requires_the_gateway_token_and_the_plain_one_passes_it_on(plain, tls, monkeypatch):
    from depthpose.services.gateway.service import read_token

    assert tls["services"]["gateway"]["environment"]["DEPTHPOSE_GATEWAY_TOKEN"] == TLS_TOKEN
    assert plain["services"]["gateway"]["environment"]["DEPTHPOSE_GATEWAY_TOKEN"] == ""  # none by default
    argv = ["docker-compose", "--project-directory", str(REPO), "-f", str(COMPOSE), "-f", str(TLS_OVERRIDE), "config"]
    clean = {k: v for k, v in os.environ.items() if not k.startswith(("DEPTHPOSE_", "COMPOSE_"))}
    refused = subprocess.run(argv, capture_output=True, text=True, cwd=REPO, env=clean, timeout=60)
    assert refused.returncode != 0 and "the TLS variant needs DEPTHPOSE_GATEWAY_TOKEN" in refused.stderr
    # What the gateway makes of the two environments (an empty token is none).
    for value, token in (("", None), (TLS_TOKEN, TLS_TOKEN)):
        monkeypatch.setenv("DEPTHPOSE_GATEWAY_TOKEN", value)
        assert read_token(None) == token


# ----------------------------------------------------------------------------- zenoh configs


def test_every_zenoh_config_is_valid_for_the_installed_zenoh():
    files = sorted((DEPLOY / "zenoh").glob("*.json5"))
    assert {f.name for f in files} >= {
        "router.json5",
        "client.json5",
        "peer.json5",
        "router-tls.json5",
        "client-tls.json5",
        "router-acl.json5",
    }
    for path in files:
        loaded = json.loads(str(zenoh.Config.from_file(str(path))))  # unknown keys are refused
        assert loaded["scouting"]["multicast"]["enabled"] is False, path.name
        assert loaded["scouting"]["gossip"]["enabled"] is False, path.name
        if "tls" in path.name or "acl" in path.name:
            assert loaded["transport"]["link"]["protocols"] == ["tls"], path.name
            assert loaded["transport"]["link"]["tls"]["enable_mtls"] is True, path.name


# ----------------------------------------------------------------------------- Dockerfile


def dockerfile_stages(path: Path) -> list[list[tuple[str, str]]]:
    """The instructions of each stage: (INSTRUCTION, arguments), continuations joined."""
    text = re.sub(r"\\\n", " ", path.read_text())
    stages: list[list[tuple[str, str]]] = [[]]
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        instruction, _, rest = line.partition(" ")
        if instruction.upper() == "FROM":
            stages.append([])
        stages[-1].append((instruction.upper(), rest.strip()))
    return stages


def test_the_dockerfile_is_multi_stage_and_its_final_stage_runs_unprivileged_without_build_tools():
    preamble, *stages = dockerfile_stages(DEPLOY / "Dockerfile")
    assert len(stages) >= 2
    final = stages[-1]
    args = dict(re.match(r"(\w+)=?(.*)", a).groups() for i, a in final if i == "ARG")
    users = [a for i, a in final if i == "USER"]
    assert users, "no USER in the final stage"
    user = re.sub(r"\$\{(\w+)\}", lambda m: args[m.group(1)], users[-1]).split(":")[0]
    assert user not in ("", "0", "root")
    assert int(user) >= 1000
    runs = " ".join(a for i, a in final if i == "RUN")
    for tool in ("apt-get install", "gcc", "build-essential", "pip install", "make "):
        assert tool not in runs, tool
    assert "pip uninstall" in runs  # the base image's installers leave too
    assert any(i == "COPY" and a.startswith("--from=") for i, a in final)
    volumes = " ".join(a for i, a in final if i == "VOLUME")
    env = " ".join(a for i, a in final if i == "ENV")
    assert "/data" in volumes and "DEPTHPOSE_DATA=/data" in env and "DEPTHPOSE_CACHE=/cache" in env
    assert any(i == "ENTRYPOINT" for i, a in final)


def test_the_dockerfile_copies_what_exists_and_what_the_build_context_keeps():
    ignore = [
        line.strip()
        for line in (REPO / ".dockerignore").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]
    assert ignore[0] == "*"  # an allow-list: nothing else reaches the daemon
    kept = {line[1:].rstrip("/") for line in ignore if line.startswith("!")}
    for stage in dockerfile_stages(DEPLOY / "Dockerfile")[1:]:
        for instruction, arguments in stage:
            if instruction != "COPY" or arguments.startswith("--from="):
                continue
            *sources, _ = shlex.split(arguments)
            for source in sources:
                assert (REPO / source).exists(), source
                assert source.rstrip("/") in kept, f"{source} is not in .dockerignore's allow-list"
    copied_zenoh = [
        a
        for s in dockerfile_stages(DEPLOY / "Dockerfile")
        for i, a in s
        if i == "COPY" and a.startswith("deploy/zenoh ")
    ]
    assert copied_zenoh == [f"deploy/zenoh {IMAGE_ZENOH_DIR}"]


# ----------------------------------------------------------------------------- entry point


@pytest.fixture
def stand_in(tmp_path):
    """A ``depthpose`` on PATH that logs its arguments; ``data check`` passes once ``fetched`` exists."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    script = bin_dir / "depthpose"
    script.write_text(
        '#!/bin/sh\necho "$*" >> "$CALLS"\n'
        'if [ "$1 $2" = "data check" ]; then [ -f "$DEPTHPOSE_DATA/fetched" ]; exit; fi\n'
        'if [ "$1 $2" = "data fetch" ]; then touch "$DEPTHPOSE_DATA/fetched"; fi\n'
    )
    script.chmod(0o755)
    data = tmp_path / "data"
    data.mkdir()

    def run(*args: str, fetch: str = "1") -> tuple[int, list[str]]:
        calls = tmp_path / "calls"
        calls.unlink(missing_ok=True)
        env = {
            "PATH": f"{bin_dir}:/usr/bin:/bin",
            "CALLS": str(calls),
            "DEPTHPOSE_DATA": str(data),
            "DEPTHPOSE_FETCH_DATA": fetch,
        }
        code = subprocess.run(
            ["sh", str(DEPLOY / "docker-entrypoint.sh"), *args], env=env, capture_output=True, timeout=30
        ).returncode
        return code, calls.read_text().splitlines() if calls.exists() else []

    run.data = data
    return run


def test_the_entry_point_fetches_missing_data_once_before_a_service_that_needs_it(stand_in):
    assert stand_in("service", "features") == (
        0,
        ["data check", "data check", "data fetch --no-progress", "service features"],
    )
    assert stand_in("service", "features") == (0, ["data check", "service features"])  # present now


def test_the_entry_point_leaves_the_data_alone_for_other_commands_or_when_told_to(stand_in):
    assert stand_in("service", "gateway") == (0, ["service gateway"])
    assert stand_in("service", "lookup", "--help") == (0, ["service lookup --help"])
    code, calls = stand_in("service", "lookup", fetch="0")
    assert code == 1 and "data fetch --no-progress" not in calls and "service lookup" not in calls
    assert not (stand_in.data / "fetched").exists()
