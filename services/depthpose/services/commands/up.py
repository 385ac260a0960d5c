"""``depthpose up | service NAME | router``: the streaming system over Zenoh.

``up`` starts a zenoh router and every service as its own process (see
:mod:`depthpose.services.supervisor`); ``service NAME`` runs one service (deployments);
``router`` runs a zenoh router (multi-machine set-ups without Docker).  ``watch``, which
prints what arrives on the pose topics, is a client command (:mod:`depthpose.commands.watch`).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import socket
import time
from collections.abc import Sequence
from pathlib import Path

from depthpose import bus
from depthpose.camera import CAMERA_PRESETS
from depthpose.cli import CommandError, StopFlag, add_database_option, positive_float
from depthpose.config import ConfigError, resolve_options, suppress_defaults
from depthpose.messages import MAX_TRACKED_PEOPLE
from depthpose.services import SERVICES
from depthpose.services.gateway.settings import GatewaySettings
from depthpose.sources.base import SourceError
from depthpose.sources.spec import DEFAULT_CLIP, SYNTAX, check_spec

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    _register_up(subparsers)
    _register_service(subparsers)
    _register_router(subparsers)


def _add_config_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="TOML configuration file (default $DEPTHPOSE_CONFIG); flags win over it, "
        "environment variables (DEPTHPOSE_ZENOH_MODE, _CONNECT, _LISTEN, "
        "DEPTHPOSE_CAMERA_ID) in between",
    )


# ----------------------------------------------------------------------------- service


def _register_service(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "service",
        help="run one service (capture, features, lookup, fusion)",
        description="Run one service of the pipeline as this process, until Ctrl-C or SIGTERM. "
        "Options come from flags, the environment and a TOML file (--config), in that "
        "precedence; the file's [NAME] table holds the service's options by flag name.",
    )
    services = parser.add_subparsers(dest="service", metavar="NAME", required=True)
    for name, module_name in SERVICES.items():
        module = importlib.import_module(module_name)
        sub = services.add_parser(name, help=(module.__doc__ or "").strip().splitlines()[0], description=module.__doc__)
        module.add_options(sub)
        _add_config_option(sub)
        suppress_defaults(sub)
        sub.set_defaults(func=run_service)


def _resolve(add_options, args: argparse.Namespace, section: str) -> argparse.Namespace:
    explicit = {
        k: v for k, v in vars(args).items() if k not in ("func", "command", "service", "data", "verbose", "config")
    }
    try:
        return resolve_options(
            add_options,
            argparse.Namespace(**explicit),
            section=section,
            config_file=getattr(args, "config", None),
            shared_options=bus.add_node_options,
            sections=(*SERVICES, "router"),
        )
    except ConfigError as exc:
        raise CommandError(str(exc)) from None


def run_service(args: argparse.Namespace) -> int:
    module = importlib.import_module(SERVICES[args.service])
    ns = _resolve(module.add_options, args, args.service)
    try:
        settings = module.settings_from(ns, data_dir=args.data)
        return module.main(settings)
    except (ValueError, FileNotFoundError, bus.NoRouterError) as exc:
        raise CommandError(f"{args.service}: {exc}") from None


# ----------------------------------------------------------------------------- router


def _register_router(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "router",
        help="run a zenoh router (the hub services and clients connect to)",
        description="A zenoh router (the zenoh library in router mode, no zenohd needed): services in "
        "client mode and game clients connect to it. Listens on loopback by default; "
        "give --listen tcp/0.0.0.0:7447 for other machines.",
    )
    _add_router_options(parser)
    _add_config_option(parser)
    suppress_defaults(parser)
    parser.set_defaults(func=run_router)


def _add_router_options(parser: argparse.ArgumentParser) -> None:
    bus.add_bus_options(parser, router=True)


def run_router(args: argparse.Namespace) -> int:
    ns = _resolve(_add_router_options, args, "router")
    try:
        settings = bus.bus_settings(ns, router=True)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    stop = StopFlag()
    with bus.open_session(settings) as session:
        token = session.liveliness().declare_token(bus.alive_key("router", bus.instance_id("router")))
        log.info("zenoh router listening on %s", ", ".join(settings.listen))
        while not stop() and not bus.supervisor_gone():
            time.sleep(0.2)  # idle until a signal; the router works on zenoh's threads
        token.undeclare()
    return 0


# ----------------------------------------------------------------------------- up


def _register_up(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "up",
        help="start the whole system: a zenoh router and every service",
        description="Start a zenoh router and the capture, features, lookup and fusion services, each "
        "as its own process, for one camera; print where to look; restart a service that "
        "dies (with back-off); stop everything on Ctrl-C or SIGTERM. Capture simulates "
        "--motion through --camera (default), or streams --source SPEC: a recording, a RealSense or "
        "Azure Kinect camera or recording, a plug-in (docs/cameras.md).",
    )
    parser.add_argument(
        "--source",
        action="append",
        metavar="SPEC",
        help=f"where the frames come from: {SYNTAX} (docs/cameras.md; default: the simulator); once per "
        "--camera-id when repeated",
    )
    parser.add_argument(
        "--background",
        type=Path,
        metavar="FILE",
        help="the empty scene from a background file (depthpose record --background)",
    )
    parser.add_argument(
        "--plugin-option", nargs="+", default=[], metavar="KEY=VALUE", help="options of a plug-in source"
    )
    parser.add_argument(
        "--camera", default="sr4000", choices=sorted(CAMERA_PRESETS), help="simulated camera preset (default sr4000)"
    )
    parser.add_argument(
        "--motion",
        default=DEFAULT_CLIP,
        metavar="FILE",
        help=f"motion clip to simulate: CMU clip name or .amc/.bvh file (default {DEFAULT_CLIP})",
    )
    parser.add_argument("--recording", type=Path, metavar="REC.npz", help="stream a recording (as --source REC.npz)")
    parser.add_argument(
        "--fps",
        type=positive_float,
        default=None,
        help="frame rate (default 30 simulated; a recording's own timestamps; a camera its own)",
    )
    parser.add_argument(
        "--pace",
        choices=("realtime", "max"),
        default="realtime",
        help="realtime (default): frames at their rate, a stage that cannot keep up drops stale ones; max: the "
        "next frame when the previous one's pose is back (every frame tracked, as depthpose track does)",
    )
    parser.add_argument(
        "--camera-id",
        action="append",
        metavar="ID",
        help=f"camera id in the key expressions (default {bus.DEFAULT_CAMERA}); repeat it for several cameras on "
        "this machine, each with its own capture, features, lookup and fusion (docs/services.md, 'Several "
        "cameras'): all stream the same --source / --motion unless --source is repeated, one per camera, in order",
    )
    parser.add_argument(
        "--max-people",
        type=int,
        default=None,
        metavar="N",
        help="track the N nearest people in view of each camera, 1-6 (default 2); the others are listed as detected",
    )
    parser.add_argument(
        "--endpoint",
        default=bus.DEFAULT_ENDPOINT,
        metavar="ENDPOINT",
        help=f"where the router listens and everything connects (default {bus.DEFAULT_ENDPOINT})",
    )
    add_database_option(parser)
    parser.add_argument(
        "--log-dir",
        type=Path,
        metavar="DIR",
        help="write each service's output to DIR/NAME.log (default: this terminal)",
    )
    parser.add_argument(
        "--http-port",
        type=int,
        default=GatewaySettings.port,
        metavar="PORT",
        help=f"port of the gateway's HTTP API and viewer on 127.0.0.1 (default {GatewaySettings.port})",
    )
    add_standby_option(parser)
    _add_config_option(parser)
    parser.set_defaults(func=run_up)


def add_standby_option(parser: argparse.ArgumentParser) -> None:
    """``--standby`` / ``--no-standby``: a waiting second process per service (the default)."""
    parser.add_argument(
        "--standby",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="keep a second process of each service ready (imports, models, kernels loaded), which "
        "takes over at once when one dies (default; about 150 MB of memory each); --no-standby: "
        "a dead service is started afresh (about 1.5 s until poses are back)",
    )


def up_specs(
    *,
    endpoint: str,
    camera_id: str | Sequence[str],
    capture_args: list[str] | Sequence[list[str]],
    db: Path | None = None,
    config: Path | None = None,
    data_dir=None,
    verbose: int = 0,
    http_port: int = GatewaySettings.port,
    standby: bool = True,
    features_args: Sequence[str] = (),
):
    """The processes of ``depthpose up``: the router, the pipeline of each camera (capture last)
    and the gateway, each service of a pipeline with a standby unless ``standby`` is False.

    ``camera_id`` and ``capture_args`` are one camera's, or a list of each camera's (one
    ``capture_args`` for all, or one per camera); several cameras' processes are named
    ``<service>-<camera>``."""
    from depthpose.services.supervisor import ServiceSpec, depthpose_argv

    cameras = [camera_id] if isinstance(camera_id, str) else list(camera_id)
    per_camera = [capture_args] * len(cameras) if not capture_args or isinstance(capture_args[0], str) else capture_args
    if len(per_camera) != len(cameras):
        raise ValueError(f"{len(per_camera)} capture argument lists for {len(cameras)} cameras")
    shared = ["--config", str(config)] if config else []
    router = ["router", "--listen", endpoint, *shared]
    specs = [ServiceSpec("router", depthpose_argv(*router, data_dir=data_dir, verbose=verbose))]

    def spec(name: str, camera: str, *args: str) -> ServiceSpec:
        argv = depthpose_argv(
            "service",
            name,
            "--connect",
            endpoint,
            "--camera-id",
            camera,
            *shared,
            *args,
            data_dir=data_dir,
            verbose=verbose,
        )
        return ServiceSpec(name if len(cameras) == 1 else f"{name}-{camera}", argv, standby=standby)

    for camera in cameras:
        specs += [
            spec("features", camera, *features_args),
            spec("lookup", camera, *(["--db", str(db)] if db else [])),
            spec("fusion", camera),
        ]
    specs.append(
        ServiceSpec(
            "gateway",
            depthpose_argv(
                "service",
                "gateway",
                "--connect",
                endpoint,
                "--camera-id",
                cameras[0],
                *shared,
                "--port",
                str(http_port),
                data_dir=data_dir,
                verbose=verbose,
            ),
            standby=standby,
        )
    )
    for camera, capture in zip(cameras, per_camera):
        specs.append(spec("capture", camera, *capture, "--wait-for", "features", "fusion"))
    return specs


def _check_motion(clip: str, data_dir: Path | None) -> None:
    """A clip that the capture service could not load is one error line here, not a capture
    that fails and restarts forever."""
    from depthpose.motion.clip import MotionFormatError
    from depthpose.motion.files import load_source_motion

    try:
        load_source_motion(clip, data_dir)
    except (FileNotFoundError, ValueError, MotionFormatError) as exc:
        raise CommandError(f"cannot simulate {clip!r}: {exc}") from None


def _check_recording(path: Path) -> None:
    """A recording that the capture service could not read is one error line here."""
    from depthpose.recording import Recording, RecordingError

    try:
        Recording.load(path)
    except RecordingError as exc:
        raise CommandError(str(exc)) from None


def capture_arguments(args: argparse.Namespace, source_spec: str | None = None) -> tuple[list[str], str, str]:
    """The capture service's arguments of ``up``'s flags (``source_spec``: one camera's of the
    ``--source`` given, else ``args.source``), what it streams and at which rate (the banner).

    Checks what fails at once (files, the SPEC and its SDK) rather than start a capture that fails.
    """
    if source_spec is None and isinstance(args.source, list):
        source_spec = args.source[0] if len(args.source) == 1 else None
    elif source_spec is None:
        source_spec = args.source
    args = argparse.Namespace(**{**vars(args), "source": source_spec})
    if args.recording is not None and args.source is not None:
        raise CommandError("give --source or --recording, not both")
    if args.recording is not None and not args.recording.is_file():
        raise CommandError(f"no recording at {args.recording}")
    if args.background is not None and not args.background.is_file():
        raise CommandError(f"no background file at {args.background}")
    if args.source is not None:
        try:
            spec = check_spec(args.source)  # the capture service opens it; here only what fails at once
        except SourceError as exc:
            raise CommandError(str(exc)) from None
        capture_args = ["--source", args.source]
        source = f"source {spec}"
        simulated = spec.kind == "sim"
    elif args.recording is not None:
        capture_args = ["--recording", str(args.recording)]
        source = f"recording {args.recording}"
        simulated = False
    else:
        capture_args = ["--motion", args.motion]
        source = f"simulated {args.motion} through {args.camera}"
        simulated = True
    if simulated:
        capture_args += ["--camera", args.camera]
        clip = args.motion if args.source is None else (spec.target or DEFAULT_CLIP)
        _check_motion(clip, args.data)
    recording = (
        args.recording if args.source is None else (Path(spec.target or "") if spec.kind == "recording" else None)
    )
    if recording is not None:
        _check_recording(recording)
    if args.background is not None:
        capture_args += ["--background", str(args.background)]
    if args.plugin_option:
        capture_args += ["--plugin-option", *args.plugin_option]
    if args.fps is not None:
        capture_args += ["--fps", str(args.fps)]
    if getattr(args, "pace", "realtime") != "realtime":
        capture_args += ["--pace", args.pace]
    rate = f"{args.fps:g} fps" if args.fps else ("30 fps" if simulated else "its own frame rate")
    return capture_args, source, rate


def check_ports_free(endpoint: str, http_port: int, *, http_host: str = GatewaySettings.host) -> None:
    """One clear error when the router's TCP (or TLS) port or the gateway's is taken: a second
    ``depthpose up`` would otherwise start services that join the first one's router while its
    own router and gateway fail and restart forever."""
    proto, host, port = _endpoint_address(endpoint)
    checks = [("the gateway's", http_host, http_port, "--http-port")]
    if proto in ("tcp", "tls") and port is not None:
        checks.insert(0, ("the router's", host, port, "--endpoint"))
    for what, where, number, flag in checks:
        family = socket.AF_INET6 if ":" in where else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a port in TIME_WAIT is free
            try:
                probe.bind((where, number))
            except OSError as exc:
                raise CommandError(
                    f"{what} port {where}:{number} is taken ({exc.strerror}): is another `depthpose up` "
                    f"running? Stop it, or choose another port with {flag}"
                ) from None


#: How long ``up`` waits for a router that may already answer on its endpoint (seconds).
PREFLIGHT_TIMEOUT_S = 1.0


def _endpoint_address(endpoint: str) -> tuple[str, str, int | None]:
    """(protocol, host, port) of a zenoh endpoint (port None when it names none)."""
    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    return proto, host.strip("[]"), int(port) if port.isdigit() else None


def check_no_system(endpoint: str, camera_id: str) -> None:
    """One clear error when a zenoh router answers at ``endpoint`` already (another system: a second
    ``up`` would join its services to it), naming the camera's live services there, if any."""
    proto, host, port = _endpoint_address(endpoint)
    if proto in ("tcp", "tls") and port is not None:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.settimeout(PREFLIGHT_TIMEOUT_S)
            if probe.connect_ex((host, port)) != 0:
                return  # nothing listens there: the usual case, found at once
    try:
        session = bus.open_session(bus.BusSettings(connect=(endpoint,), connect_timeout_s=PREFLIGHT_TIMEOUT_S))
    except (bus.NoRouterError, ValueError):
        return  # no router (a port held by another program: check_ports_free says so)
    with session:
        services = sorted({s for s, _ in bus.alive_instances(session, camera=camera_id, timeout=PREFLIGHT_TIMEOUT_S)})
    if services:
        raise CommandError(
            f"camera {camera_id} runs already at {endpoint} ({', '.join(services)}): another `depthpose up` serves it. "
            "Stop it, or start this one with another --endpoint and another --camera-id"
        )
    raise CommandError(
        f"a zenoh router answers at {endpoint} already: another `depthpose up` or router runs there. "
        "Stop it, or choose another --endpoint"
    )


def camera_sources(args: argparse.Namespace) -> list[tuple[str, str | None]]:
    """(camera id, its --source or None) of each camera of ``up``'s flags: ``--camera-id`` (default
    cam0) once or repeated; ``--source`` once for all or once per camera."""
    cameras = args.camera_id or [bus.DEFAULT_CAMERA]
    for camera in cameras:
        try:
            bus.check_camera_id(camera)
        except ValueError as exc:
            raise CommandError(str(exc)) from None
    if len(set(cameras)) != len(cameras):
        raise CommandError(f"--camera-id names a camera twice: {', '.join(cameras)}")
    sources = args.source or [None]
    if len(sources) not in (1, len(cameras)):
        raise CommandError(
            f"{len(sources)} --source for {len(cameras)} cameras: give one for all of them, or one per --camera-id"
        )
    return list(zip(cameras, sources * len(cameras) if len(sources) == 1 else sources))


def run_up(args: argparse.Namespace) -> int:
    from depthpose.services.supervisor import Supervisor

    cameras = camera_sources(args)
    if args.db is not None and not args.db.is_file():
        raise CommandError(f"no pose database at {args.db}")
    captures = [capture_arguments(args, source) for _, source in cameras]
    if not 1 <= args.http_port <= 65535:
        raise CommandError(f"--http-port must be 1-65535, got {args.http_port}")
    features_args: list[str] = []
    if args.max_people is not None:
        if not 1 <= args.max_people <= MAX_TRACKED_PEOPLE:
            raise CommandError(f"--max-people must be 1-{MAX_TRACKED_PEOPLE}, got {args.max_people}")
        features_args = ["--max-people", str(args.max_people)]
    for camera, _ in cameras:
        check_no_system(args.endpoint, camera)
    check_ports_free(args.endpoint, args.http_port)
    specs = up_specs(
        endpoint=args.endpoint,
        camera_id=[camera for camera, _ in cameras],
        capture_args=[capture for capture, _, _ in captures],
        db=args.db,
        config=args.config,
        data_dir=args.data,
        verbose=args.verbose,
        http_port=args.http_port,
        standby=args.standby,
        features_args=features_args,
    )
    logging.getLogger("depthpose.services.supervisor").setLevel(logging.INFO)
    stop = StopFlag()
    lines = [f"camera {camera}, {source} at {rate}" for (camera, _), (_, source, rate) in zip(cameras, captures)]
    cam = cameras[0][0] if len(cameras) == 1 else "*"
    print(
        f"depthpose up: {'; '.join(lines)}\n"
        f"  router    {args.endpoint}  (zenoh; clients connect here in client mode)\n"
        f"  poses     {bus.pose_key(cam)}  (msgpack, fields in docs/messages.md)\n"
        f"  metrics   {bus.metrics_key(cam)}  (published every second, also queryable)\n"
        f"  services  {bus.alive_key()}  (liveliness tokens)\n"
        f"  viewer    http://127.0.0.1:{args.http_port}/  (HTTP API under /api/v1, docs at /docs)\n"
        f"  watch     depthpose watch --connect {args.endpoint}\n"
        "Ctrl-C stops everything.",
        flush=True,
    )
    supervisor = Supervisor(specs, log_dir=args.log_dir)
    supervisor.start()
    try:
        supervisor.run(stop)
    finally:
        supervisor.stop()
    restarts = {k: v for k, v in supervisor.restarts.items() if v}
    print(
        "depthpose up: stopped"
        + (f"; restarts: {', '.join(f'{k} {v}' for k, v in restarts.items())}" if restarts else ""),
        flush=True,
    )
    return 0
