"""``depthpose health SERVICE...``: are these services of a camera live on the zenoh network?

A container health check (``docker-compose.yml``) and a quick look on a bare host: connects to
the router as a client, asks for the liveliness tokens of each named service for the camera
(``depthpose/@alive/<service>/<camera>.<host>.<pid>``, declared while a service runs) and the
live instances' metrics, and exits 0 when every service has one and none of them reports a
problem (capture: a camera that has sent no frame for 2 s) nor is still starting (no output
yet: compiling its kernels), 1 otherwise, naming what is missing, wrong or starting.  ``--this-host``
counts only instances on the host (container) it runs on, so a container checks its own
service rather than a twin elsewhere.  The zenoh options come from the flags, the
environment and ``--config`` as for ``depthpose service`` (the same ``DEPTHPOSE_ZENOH_*``
variables), so a check run beside a service reaches the same router the same way.
"""

from __future__ import annotations

import argparse
import socket
from collections.abc import Iterable
from pathlib import Path

import zenoh

from depthpose import bus
from depthpose.cli import CommandError, positive_float
from depthpose.config import ConfigError, resolve_options, suppress_defaults
from depthpose.messages import MetricsMessage

#: The services a liveliness check knows (those with one instance per camera).
CHECKED_SERVICES: tuple[str, ...] = ("capture", "features", "lookup", "fusion")
#: How long the liveliness query waits for the tokens (seconds).
DEFAULT_TIMEOUT_S = 2.0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "health",
        help="exit 0 when the named services of a camera are live on the zenoh network",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
    )
    parser.add_argument(
        "services",
        nargs="+",
        choices=CHECKED_SERVICES,
        metavar="SERVICE",
        help=f"services to look for: {', '.join(CHECKED_SERVICES)}",
    )
    _add_options(parser)
    parser.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="TOML configuration file of the services (default $DEPTHPOSE_CONFIG)",
    )
    suppress_defaults(parser)
    parser.set_defaults(func=run_health)


def _add_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--this-host", action="store_true", default=False, help="only instances running on this host (this container)"
    )
    parser.add_argument(
        "--timeout",
        type=positive_float,
        default=DEFAULT_TIMEOUT_S,
        metavar="S",
        help=f"wait S seconds for the answers (default {DEFAULT_TIMEOUT_S:g})",
    )
    parser.add_argument(
        "--camera-id",
        default=bus.DEFAULT_CAMERA,
        metavar="ID",
        help=f"the camera whose services to look for (default {bus.DEFAULT_CAMERA})",
    )
    parser.add_argument(
        "--connect",
        nargs="+",
        metavar="ENDPOINT",
        default=[bus.DEFAULT_ENDPOINT],
        help=f"the router (default {bus.DEFAULT_ENDPOINT})",
    )
    parser.add_argument(
        "--zenoh-config",
        type=Path,
        metavar="FILE",
        default=None,
        help="a zenoh JSON5 config file (TLS certificates, ...)",
    )


def host_chunk() -> str:
    """This host's part of an instance id (see :func:`depthpose.bus.instance_id`)."""
    return bus.instance_id(bus.DEFAULT_CAMERA, pid=0).split(".")[1]


def live_services(
    session: zenoh.Session, services: Iterable[str], camera: str, *, this_host: bool, timeout: float
) -> dict[str, list[str]]:
    """The live instances of each of ``services`` for ``camera`` (on this host with ``this_host``)."""
    found: dict[str, list[str]] = {service: [] for service in services}
    host = host_chunk()
    for service, instance in bus.alive_instances(session, camera=camera, timeout=timeout):
        if service in found and (not this_host or instance.split(".")[1] == host):
            found[service].append(instance)
    return found


def run_health(args: argparse.Namespace) -> int:
    explicit = {
        k: v for k, v in vars(args).items() if k not in ("func", "command", "services", "data", "verbose", "config")
    }
    try:
        ns = resolve_options(
            _add_options,
            argparse.Namespace(**explicit),
            section="health",
            config_file=getattr(args, "config", None),
            shared_options=bus.add_node_options,
        )
        # A health check must answer, not wait for a router that is down: it gives up after --timeout.
        settings = bus.BusSettings(
            mode="client",
            connect=tuple(ns.connect),
            shared_memory=False,
            zenoh_config=ns.zenoh_config,
            connect_timeout_s=ns.timeout,
        )
        camera = bus.check_camera_id(ns.camera_id)
        session = bus.open_session(settings, hint="is the system running there? Check --connect, or --timeout S")
    except (ConfigError, ValueError, bus.NoRouterError) as exc:
        raise CommandError(str(exc)) from None
    with session:
        found = live_services(session, args.services, camera, this_host=ns.this_host, timeout=ns.timeout)
        reports = reported_metrics(session, found, camera, timeout=ns.timeout)
    where = f" on {socket.gethostname()}" if ns.this_host else ""
    missing = [service for service, instances in found.items() if not instances]
    for service, instances in found.items():
        print(f"{service}[{camera}]{where}: {', '.join(instances) or 'none live'}", flush=True)
        for instance in instances:
            report = reports.get(instance)
            if report is not None and report.problems:
                print(f"{service}[{camera}]{where}: {instance} unhealthy: {'; '.join(report.problems)}", flush=True)
            if report is not None and report.starting:
                print(f"{service}[{camera}]{where}: {instance} starting: {report.starting}", flush=True)
    unwell = any(r.problems or r.starting for r in reports.values())
    return 1 if missing or unwell else 0


def reported_metrics(
    session: zenoh.Session, found: dict[str, list[str]], camera: str, *, timeout: float
) -> dict[str, MetricsMessage]:
    """Per live instance of ``found`` (service -> instances), its metrics: the problems it
    reports (:attr:`depthpose.messages.MetricsMessage.problems`) and whether it is still
    ``starting``; an instance that does not answer in time is missing here (liveliness says it
    is there: it counts as healthy)."""
    reports: dict[str, MetricsMessage] = {}
    for service, instances in found.items():
        if not instances:
            continue
        for metrics in bus.query_metrics(session, camera, service, timeout=timeout):
            if metrics.instance in instances:
                reports[metrics.instance] = metrics
    return reports
