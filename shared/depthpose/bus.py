"""The services' transport over Eclipse Zenoh: configuration, key expressions, service nodes.

Topology of the embedded default (``depthpose up``): one zenoh router listening on
:data:`DEFAULT_ENDPOINT` (loopback) and every service a zenoh *client* of it, with
multicast scouting and gossip off; a game or a test reaches the poses by connecting to the
same endpoint.  (With scouting and gossip off, peers only meet the peers they connect to
explicitly, and a peer does not forward between two others: a router hub is the one
configuration where every service and every client sees every topic through one address.)
Multi-machine: the router listens on a routable address (``depthpose router --listen
tcp/0.0.0.0:7447``) and services elsewhere ``--connect`` to it.

Every key expression is built here (:func:`frame_key` ... :func:`alive_key`), per camera::

    depthpose/<camera>/frame | background | features | hypothesis | pose
    depthpose/<camera>/metrics/<service>/<instance>
    depthpose/<camera>/clock/<service>/<instance>    (queryable: the instance's wall clock)
    depthpose/@alive/<service>/<instance>            (liveliness tokens)

A :class:`ServiceNode` is the shell each service is built on: it declares its inputs as
:class:`Inbox` es (bounded; the newest message wins and the dropped ones are counted), its
outputs as BLOCK publishers, counts received, dropped and rejected messages (with the
reason of :data:`depthpose.messages.REASONS`), publishes and serves its metrics, answers
queries for its wall clock (:class:`ClockOffset` measures another host's against it), and
holds a liveliness token while it runs.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import os
import re
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from types import FrameType
from typing import TYPE_CHECKING, Any, Self, TypeVar

import numpy as np
import zenoh

from depthpose.messages import Message, MessageError, MetricsMessage, decode, encode

# argparse, pathlib, socket and signal are imported where they are used (the services' options,
# instance_id, run_node): a game's `import depthpose.client`, which imports this module, needs
# none of them (about 10 ms of its 0.2 s).
if TYPE_CHECKING:
    import argparse
    from pathlib import Path

log = logging.getLogger(__name__)

#: Where the router listens and every service and client connects, by default.
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: The camera id of a single-camera set-up.
DEFAULT_CAMERA = "cam0"
#: How long a client command waits for its router before it gives up, by default (seconds); a
#: service, which waits for its router, says so after this long.
DEFAULT_CONNECT_TIMEOUT_S = 3.0
#: Zenoh session modes a service may run in (``router``: ``depthpose router`` only).
MODES: tuple[str, ...] = ("client", "peer", "router")
#: Set by the supervisor in its children: a service whose parent is no longer this process
#: stops (so that a SIGKILLed ``depthpose up`` leaves no orphans behind).
SUPERVISOR_ENV = "DEPTHPOSE_SUPERVISOR_PID"
#: Set by the supervisor in a standby process (:func:`await_promotion`): the file descriptor
#: on which it says that it is ready.
STANDBY_ENV = "DEPTHPOSE_STANDBY"
#: Set by the supervisor in a process that will have a standby: the file descriptor on which it
#: says that it has produced its first output (:func:`announce_warm`).
WARM_ENV = "DEPTHPOSE_WARM_FD"
#: The exit code of a supervised node that stayed unhealthy (``NodeSettings.restart_after_s``).
EXIT_UNHEALTHY = 75

_CAMERA_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")
_ROOT = "depthpose"


# ----------------------------------------------------------------------------- key expressions


def check_camera_id(camera: str) -> str:
    """``camera`` if it is a valid camera id: 1-64 of ``A-Z a-z 0-9 _ -`` (one key chunk)."""
    if not isinstance(camera, str) or not _CAMERA_ID.fullmatch(camera):
        raise ValueError(f"`camera` must be 1-64 letters, digits, '_' or '-', got {camera!r}")
    return camera


def frame_key(camera: str) -> str:
    return f"{_ROOT}/{check_camera_id(camera)}/frame"


def background_key(camera: str) -> str:
    return f"{_ROOT}/{check_camera_id(camera)}/background"


def features_key(camera: str) -> str:
    return f"{_ROOT}/{check_camera_id(camera)}/features"


def hypothesis_key(camera: str) -> str:
    return f"{_ROOT}/{check_camera_id(camera)}/hypothesis"


def pose_key(camera: str = "*") -> str:
    """The poses of one camera, or of every camera with the default ``*``."""
    return f"{_ROOT}/{camera if camera == '*' else check_camera_id(camera)}/pose"


def metrics_key(camera: str = "*", service: str = "*", instance: str = "*") -> str:
    """Metrics of one service instance; ``*`` matches any camera, service or instance."""
    return f"{_ROOT}/{camera if camera == '*' else check_camera_id(camera)}/metrics/{service}/{instance}"


def clock_key(camera: str = "*", service: str = "*", instance: str = "*") -> str:
    """The clock of a service instance (a queryable answering its wall clock); ``*`` matches any."""
    return f"{_ROOT}/{camera if camera == '*' else check_camera_id(camera)}/clock/{service}/{instance}"


def alive_key(service: str = "*", instance: str = "*") -> str:
    """The liveliness token of a service instance; ``*`` matches any."""
    return f"{_ROOT}/@alive/{service}/{instance}"


def instance_id(camera: str, *, pid: int | None = None) -> str:
    """``<camera>.<host>.<pid>``: names a service instance in its keys (one key chunk)."""
    import socket

    host = re.sub(r"[^A-Za-z0-9_-]", "-", socket.gethostname()) or "host"
    return f"{check_camera_id(camera)}.{host}.{os.getpid() if pid is None else pid}"


def parse_instance(instance: str) -> tuple[str, int]:
    """(camera, pid) of an :func:`instance_id`."""
    camera, _, rest = instance.partition(".")
    try:
        return check_camera_id(camera), int(rest.rsplit(".", 1)[-1])
    except ValueError:
        raise ValueError(f"not a depthpose instance id: {instance!r}") from None


def camera_instances(camera: str) -> str:
    """The instance chunk matching every instance of one camera (for liveliness queries)."""
    return f"{check_camera_id(camera)}.$*"


# ----------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class BusSettings:
    """How a process joins the zenoh network.

    The settings win over the same keys of ``zenoh_config``, a zenoh JSON5 configuration
    file that supplies everything else (TLS, access control, authentication, ...).
    """

    mode: str = "client"
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    listen: tuple[str, ...] = ()
    #: Off by default: the embedded set-up is explicit endpoints on loopback only.
    multicast_scouting: bool = False
    gossip: bool = False
    #: Zenoh's shared-memory transport between processes on one host (messages >= 3 KB).
    shared_memory: bool = True
    zenoh_config: Path | None = None
    #: A client gives up (:class:`NoRouterError`) when no router answers within this many
    #: seconds; None: it waits for its router (the services), saying so after
    #: :data:`DEFAULT_CONNECT_TIMEOUT_S`.  Peers and routers do not wait.
    connect_timeout_s: float | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"`mode` must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.connect_timeout_s is not None and not 0 < self.connect_timeout_s < math.inf:
            raise ValueError(f"`connect_timeout_s` must be a finite number > 0 or None, got {self.connect_timeout_s!r}")
        for name in ("connect", "listen"):
            endpoints = tuple(getattr(self, name))
            bad = [e for e in endpoints if not isinstance(e, str) or "/" not in e]
            if bad:
                raise ValueError(f"`{name}` endpoints look like tcp/127.0.0.1:7447, got {bad[0]!r}")
            object.__setattr__(self, name, endpoints)
        if self.mode == "client" and not self.connect:
            raise ValueError("a client needs at least one `connect` endpoint (the router)")

    @classmethod
    def router(cls, listen: tuple[str, ...] = (DEFAULT_ENDPOINT,), **kwargs: Any) -> BusSettings:
        return cls(mode="router", connect=(), listen=listen, **kwargs)


#: Client reconnection: first retry after this, doubling up to the maximum (ms).  A restarted
#: router is up about 1-1.5 s after it went; with a 2 s maximum the clients' retries (0.2, 0.6,
#: 1.4, 3.0 s after) found it at 3 s (bench faults: poses back 3.2-3.3 s, the target 3).
_RETRY = {"period_init_ms": 200, "period_max_ms": 500, "period_increase_factor": 2}


def zenoh_config(settings: BusSettings) -> zenoh.Config:
    """The :class:`zenoh.Config` of ``settings`` (on top of its ``zenoh_config`` file, if any)."""
    if settings.zenoh_config is not None:
        try:
            config = zenoh.Config.from_file(str(settings.zenoh_config))
        except zenoh.ZError as exc:
            raise ValueError(f"cannot read the zenoh config {settings.zenoh_config}: {exc}") from None
    else:
        config = zenoh.Config()
    values = {
        "mode": settings.mode,
        "connect/endpoints": list(settings.connect),
        "listen/endpoints": list(settings.listen),
        "scouting/multicast/enabled": settings.multicast_scouting,
        "scouting/gossip/enabled": settings.gossip,
        "transport/shared_memory/enabled": settings.shared_memory,
    }
    if settings.mode != "router" and settings.connect:
        timeout = settings.connect_timeout_s if settings.mode == "client" else None
        values["connect/timeout_ms"] = -1 if timeout is None else round(timeout * 1e3)
        values["connect/retry"] = _RETRY
    for key, value in values.items():
        config.insert_json5(key, json.dumps(value))
    return config


class NoRouterError(ConnectionError):
    """No zenoh router answered a client within its ``connect_timeout_s``: the message names the
    endpoints, the wait, zenoh's reason and what to change."""

    def __init__(self, settings: BusSettings, reason: str, hint: str) -> None:
        reason = re.sub(r"\s+at \S+\.rs:\d+\.?$", "", reason)  # zenoh's source location: noise here
        super().__init__(
            f"no zenoh router answered at {', '.join(settings.connect)} within {settings.connect_timeout_s:g} s "
            f"({reason}); {hint}"
        )


#: What :class:`NoRouterError` tells a user of the command line to change.
CLI_HINT = "is the system running there? Check --connect, or wait longer with --connect-timeout S"


def open_session(settings: BusSettings, *, hint: str = CLI_HINT) -> zenoh.Session:
    """A zenoh session for ``settings`` (close it: use it as a context manager).

    A client with a ``connect_timeout_s`` raises :class:`NoRouterError` (its message ends with
    ``hint``) when no router answers in time; one without waits for its router and logs a
    warning after :data:`DEFAULT_CONNECT_TIMEOUT_S` that it does.  Ctrl-C (and any signal
    handler that raises) ends the wait at once.
    """
    zenoh.init_log_from_env_or("error")
    if settings.mode != "client":
        return _open(zenoh_config(settings))
    waits = settings.connect_timeout_s is None
    log.info(
        "connecting to the zenoh router at %s (%s)",
        ", ".join(settings.connect),
        "waiting for it" if waits else f"giving up after {settings.connect_timeout_s:g} s",
    )
    first = replace(settings, connect_timeout_s=DEFAULT_CONNECT_TIMEOUT_S) if waits else settings
    try:
        return _open(zenoh_config(first))
    except zenoh.ZError as exc:
        if not waits:
            raise NoRouterError(settings, str(exc), hint) from None
    log.warning(
        "no zenoh router answers at %s after %g s; waiting for it (--connect names it; "
        "--connect-timeout S gives up instead)",
        ", ".join(settings.connect),
        DEFAULT_CONNECT_TIMEOUT_S,
    )
    return _open(zenoh_config(settings))


def _open(config: zenoh.Config) -> zenoh.Session:
    """``zenoh.open(config)``, on a helper thread when called from the main thread: zenoh blocks
    there without running Python's signal handlers, so Ctrl-C would wait for it."""
    if threading.current_thread() is not threading.main_thread():
        return zenoh.open(config)
    result: list[zenoh.Session | BaseException] = []

    def run() -> None:
        try:
            result.append(zenoh.open(config))
        except BaseException as exc:  # handed to the caller's thread
            result.append(exc)

    opener = threading.Thread(target=run, name="zenoh-open", daemon=True)
    opener.start()
    while opener.is_alive():
        opener.join(0.1)  # a signal's handler runs here; KeyboardInterrupt leaves the opener behind
    if isinstance(result[0], BaseException):
        raise result[0]
    return result[0]


def add_bus_options(parser: argparse.ArgumentParser, *, router: bool = False) -> None:
    """The zenoh options of every service (and of the router with ``router``)."""
    import argparse
    from pathlib import Path

    group = parser.add_argument_group("zenoh")
    if not router:
        group.add_argument(
            "--mode", choices=MODES[:2], default="client", help="zenoh mode (default client: through a router)"
        )
        group.add_argument(
            "--connect",
            nargs="+",
            metavar="ENDPOINT",
            default=[DEFAULT_ENDPOINT],
            help=f"endpoints to connect to (default {DEFAULT_ENDPOINT})",
        )
        add_connect_timeout_option(group, default=None)
    group.add_argument(
        "--listen",
        nargs="+",
        metavar="ENDPOINT",
        default=[DEFAULT_ENDPOINT] if router else [],
        help=f"endpoints to listen on (default {DEFAULT_ENDPOINT if router else 'none'})",
    )
    group.add_argument(
        "--multicast-scouting",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="zenoh multicast scouting (default off)",
    )
    group.add_argument(
        "--gossip", action=argparse.BooleanOptionalAction, default=False, help="zenoh gossip scouting (default off)"
    )
    group.add_argument(
        "--shared-memory",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="zenoh shared-memory transport on one host (default on)",
    )
    group.add_argument(
        "--zenoh-config",
        type=Path,
        metavar="FILE",
        default=None,
        help="a zenoh JSON5 config file for everything else (TLS, access control)",
    )


def add_connect_timeout_option(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup, *, default: float | None = DEFAULT_CONNECT_TIMEOUT_S
) -> None:
    """``--connect-timeout S``: how long a client waits for its router (None: a service's wait)."""
    from depthpose.cli import positive_float

    parser.add_argument(
        "--connect-timeout",
        type=positive_float,
        default=default,
        metavar="S",
        help=f"give up when no router answers within S seconds (default {default:g})"
        if default is not None
        else f"give up when no router answers within S seconds (default: wait for it, saying so after "
        f"{DEFAULT_CONNECT_TIMEOUT_S:g} s)",
    )


def bus_settings(ns: argparse.Namespace, *, router: bool = False) -> BusSettings:
    """The :class:`BusSettings` of options added by :func:`add_bus_options`."""
    common = {
        "listen": tuple(ns.listen),
        "multicast_scouting": ns.multicast_scouting,
        "gossip": ns.gossip,
        "shared_memory": ns.shared_memory,
        "zenoh_config": ns.zenoh_config,
    }
    if router:
        return BusSettings(mode="router", connect=(), **common)
    return BusSettings(mode=ns.mode, connect=tuple(ns.connect), connect_timeout_s=ns.connect_timeout, **common)


@dataclass(frozen=True)
class NodeSettings:
    """What every service node needs besides its own options."""

    bus: BusSettings = BusSettings()
    camera: str = DEFAULT_CAMERA
    #: Metrics are published this often (seconds) and served on request.
    metrics_period_s: float = 1.0
    #: A warmed-up node with input waiting but no output for this long reports itself degraded.
    watchdog_s: float = 2.0
    #: Under a supervisor, a node unhealthy (degraded, or another problem) this much longer
    #: exits (:data:`EXIT_UNHEALTHY`) for the supervisor to restart it: a camera silent for
    #: capture's 2 s stall timeout is restarted about 8 s after its last frame (the target: 10).
    restart_after_s: float = 6.0

    def __post_init__(self) -> None:
        check_camera_id(self.camera)
        for name in ("metrics_period_s", "watchdog_s", "restart_after_s"):
            if not 0 < getattr(self, name) < math.inf:
                raise ValueError(f"`{name}` must be a finite number > 0, got {getattr(self, name)!r}")


def add_node_options(parser: argparse.ArgumentParser) -> None:
    """The options of :class:`NodeSettings` (zenoh options included)."""
    parser.add_argument(
        "--camera-id",
        default=DEFAULT_CAMERA,
        metavar="ID",
        help=f"the camera this instance serves (default {DEFAULT_CAMERA})",
    )
    parser.add_argument(
        "--metrics-period", type=float, default=1.0, metavar="S", help="publish the metrics every S seconds (default 1)"
    )
    d = NodeSettings()
    parser.add_argument(
        "--watchdog",
        type=float,
        default=d.watchdog_s,
        metavar="S",
        help=f"input but no output for S seconds: report degraded (default {d.watchdog_s:g})",
    )
    parser.add_argument(
        "--restart-after",
        type=float,
        default=d.restart_after_s,
        metavar="S",
        help=f"under `depthpose up`: unhealthy S seconds more, exit to be restarted (default {d.restart_after_s:g})",
    )
    add_bus_options(parser)


def node_settings(ns: argparse.Namespace) -> NodeSettings:
    return NodeSettings(
        bus=bus_settings(ns),
        camera=ns.camera_id,
        metrics_period_s=ns.metrics_period,
        watchdog_s=ns.watchdog,
        restart_after_s=ns.restart_after,
    )


# ----------------------------------------------------------------------------- counting


class Counters:
    """Named counts and rejection reasons, safe to bump from zenoh's callback threads."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: collections.Counter[str] = collections.Counter()
        self._rejected: collections.Counter[str] = collections.Counter()

    def add(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counts[name] += n

    def get(self, name: str) -> int:
        with self._lock:
            return self._counts[name]

    def reject(self, reason: str) -> None:
        with self._lock:
            self._rejected[reason] += 1

    def snapshot(self) -> tuple[dict[str, int], dict[str, int]]:
        with self._lock:
            return dict(self._counts), dict(self._rejected)


class RateLimitedLog:
    """Warnings of one kind, at most ``burst`` lines per ``period_s`` seconds: a flood of invalid
    messages (an intruder, a broken client) is counted in the metrics, not written to the log a
    line each.  The next line after a period says how many were left out."""

    def __init__(self, logger: logging.Logger, *, burst: int = 10, period_s: float = 10.0) -> None:
        self._logger = logger
        self._burst = burst
        self._period_s = period_s
        self._lock = threading.Lock()
        self._window = -math.inf
        self._logged = self._left_out = 0

    def warning(self, message: str, *args: object) -> None:
        now = time.monotonic()
        with self._lock:
            if now - self._window >= self._period_s:
                if self._left_out:
                    self._logger.warning(
                        "... and %d more like it in %g s, not logged (counted in the metrics)",
                        self._left_out,
                        self._period_s,
                    )
                self._window, self._logged, self._left_out = now, 0, 0
            if self._logged >= self._burst:
                self._left_out += 1
                return
            self._logged += 1
        self._logger.warning(message, *args)


class Timings:
    """The last ``window`` values of named durations, summarised as n, p50 and p99 (ms)."""

    def __init__(self, window: int = 300) -> None:
        self._lock = threading.Lock()
        self._values: dict[str, collections.deque] = collections.defaultdict(lambda: collections.deque(maxlen=window))

    def add(self, name: str, ms: float) -> None:
        with self._lock:
            self._values[name].append(ms)

    def summary(self) -> dict[str, dict[str, float]]:
        with self._lock:
            values = {k: np.array(v) for k, v in self._values.items() if v}
        return {
            k: {"n": float(len(v)), "p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99))}
            for k, v in values.items()
        }


class Inbox:
    """The undecoded messages of one subscription, at most ``capacity`` of them.

    Zenoh's callback thread :meth:`put` s each payload; when the inbox is full the oldest
    is dropped and counted (``<name>_dropped``), so with ``capacity`` 1 the newest message
    wins and a slow stage never works on a stale frame nor lets a queue grow.  While
    ``warming_up()`` says so (the node's first output has not gone yet: kernels compiling),
    a drop is counted apart, as ``<name>_dropped_warmup``.
    """

    def __init__(
        self, name: str, counters: Counters, *, capacity: int = 1, warming_up: Callable[[], bool] | None = None
    ) -> None:
        if capacity < 1:
            raise ValueError(f"`capacity` must be >= 1, got {capacity}")
        self.name = name
        self._counters = counters
        self._warming_up = warming_up
        self._items: collections.deque[bytes] = collections.deque()
        self._capacity = capacity
        self._ready = threading.Condition()

    def put(self, payload: bytes) -> None:
        with self._ready:
            if len(self._items) >= self._capacity:
                self._items.popleft()
                warming_up = self._warming_up is not None and self._warming_up()
                self._counters.add(f"{self.name}_dropped_warmup" if warming_up else f"{self.name}_dropped")
            self._items.append(payload)
            self._counters.add(f"{self.name}_received")
            self._ready.notify()

    def take(self, timeout: float) -> bytes | None:
        """The oldest payload, waiting up to ``timeout`` seconds; None when none came."""
        with self._ready:
            if not self._items and not self._ready.wait_for(lambda: self._items, timeout):
                return None
            return self._items.popleft()

    def take_all(self) -> list[bytes]:
        """Every payload waiting, oldest first, without waiting."""
        with self._ready:
            items = list(self._items)
            self._items.clear()
            return items


# ----------------------------------------------------------------------------- service nodes


def supervised() -> bool:
    """Whether this process was started by a supervisor (:data:`SUPERVISOR_ENV`)."""
    return os.environ.get(SUPERVISOR_ENV, "").isdigit()


def announce_warm() -> None:
    """Tell the supervisor, once, that this process has produced its first output (its kernels
    compiled or loaded): its standby starts now, not while this one is still compiling
    (:data:`WARM_ENV`; nothing without a supervisor)."""
    fd = os.environ.pop(WARM_ENV, "")
    if fd.isdigit():
        try:
            os.write(int(fd), b"warm\n")
            os.close(int(fd))
        except OSError:
            pass


def await_promotion(warm_up: Callable[[], object] | None = None) -> bool:
    """A standby's wait (:data:`STANDBY_ENV` set by the supervisor), else nothing: True at once.

    A standby is a service process started ahead of need, so that a crashed or killed one is
    replaced by a process that has done its imports, loaded its models and (``warm_up``) run its
    kernels once: it says so on the descriptor the variable names and then waits, before opening
    a zenoh session or a port, until the supervisor promotes it with a line on stdin (True; later
    calls return True at once) or closes stdin (False: the caller exits, no longer needed).
    """
    ready_fd = os.environ.get(STANDBY_ENV, "")
    if not ready_fd.isdigit():
        return True
    started = time.monotonic()
    if warm_up is not None:
        try:
            warm_up()
        except Exception:  # a warm-up is an optimisation: the promoted process runs the same code again
            log.exception("standby: the warm-up failed; waiting all the same")
    log.info("standby: ready after %.1f s; waiting to be promoted", time.monotonic() - started)
    try:
        os.write(int(ready_fd), b"ready\n")
        os.close(int(ready_fd))
    except OSError:
        pass  # the supervisor does not listen: it promotes all the same
    import sys

    promoted = bool(sys.stdin.buffer.readline())
    os.environ.pop(STANDBY_ENV, None)
    if promoted:
        log.info("standby: promoted")
    return promoted


def supervisor_gone() -> bool:
    """Whether this process was started by a supervisor (:data:`SUPERVISOR_ENV`) that is gone."""
    pid = os.environ.get(SUPERVISOR_ENV, "")
    return pid.isdigit() and os.getppid() != int(pid)


M = TypeVar("M", bound=Message)
#: A zenoh entity kept by a node (subscriber, publisher, queryable, token).
E = TypeVar("E")

#: The capacity of an inbox read by :meth:`ServiceNode.take_newest`: the frames that arrived
#: while the stage worked on one, so that the newest in the stream is among them.
ORDERED_INBOX = 8
#: :meth:`ServiceNode.take_newest`: a stream's seq advances at most this many frames per second
#: (cameras run at 30-90 fps; capture counts every frame it reads) ...
MAX_SEQ_RATE = 1000.0
#: ... after this many frames of slack ...
SEQ_SLACK = 30
#: ... unless this many messages in a row, each near the one before, jump there together.
SEQ_RESYNC = 5


class _StreamOrder:
    """Where an input's stream stands: the stream and seq last taken, and when."""

    def __init__(self) -> None:
        self.stream: int | None = None
        self.seq = -1
        self.at = 0.0
        self.ahead: list[int] = []  # the seqs of the last messages that jumped ahead, in a row

    def choose(self, messages: list, now: float) -> tuple[Any | None, int, int]:
        """(the message to take or None, how many were stale, how many jumped ahead)."""
        limit = self.seq + SEQ_SLACK + MAX_SEQ_RATE * (now - self.at)
        current = [m for m in messages if m.stream == self.stream]
        stale = sum(m.seq <= self.seq for m in current)
        fresh = [m for m in current if self.seq < m.seq <= limit]
        jumped = [m for m in current if m.seq > limit]
        if fresh:
            self.ahead = []
        elif jumped:
            self.ahead = [*self.ahead, *sorted(m.seq for m in jumped)][-SEQ_RESYNC:]
            steps = [b - a for a, b in zip(self.ahead, self.ahead[1:])]
            if len(self.ahead) == SEQ_RESYNC and all(0 < step <= SEQ_SLACK for step in steps):
                fresh = [max(jumped, key=lambda m: m.seq)]  # the stream really is there now
                jumped = [m for m in jumped if m is not fresh[0]]
        others = [m for m in messages if m.stream != self.stream]
        pick = max(fresh, key=lambda m: m.seq) if fresh else (others[-1] if others else None)
        if pick is not None:
            if pick.stream != self.stream:
                self.ahead = []
            self.stream, self.seq, self.at = pick.stream, pick.seq, now
        return pick, stale, len(jumped)


class ServiceNode:
    """The zenoh shell of one service instance for one camera.

    A subclass declares its inputs (:meth:`inbox`) and outputs (:meth:`publisher`) in its
    ``__init__`` and implements :meth:`step`, which waits at most ``timeout`` seconds for
    input and handles it.  :meth:`run` declares the liveliness token (so a token means
    "subscribed and ready"), then steps until :meth:`stop`, publishing the metrics every
    ``metrics_period_s``.  Until its first output (a count of :attr:`outputs`) the node is
    *starting*: it says so in a log line and its metrics (``starting``: :attr:`warmup`, what
    the first input costs), and its inboxes count drops apart (``<input>_dropped_warmup``).
    A step that raises ``ValueError`` (the library refusing what a
    valid message holds) is logged and counted (``errors``) and the node goes on; any other
    exception ends the process (a bug: the supervisor restarts it).  Use the node as a
    context manager: leaving it undeclares all.
    """

    #: The service name in keys and logs (``capture``, ``features``, ...).
    service: str = ""
    #: Longest wait inside one :meth:`step` (seconds): the latency of stopping.
    step_timeout_s: float = 0.25
    #: Counters that count an output: the node is starting until one of them is > 0.
    outputs: tuple[str, ...] = ("published",)
    #: What the node does before its first output (logged, and reported while starting).
    warmup: str = "waiting for its first input"
    #: Whether input without output makes the node degraded (capture watches its source instead).
    watchdog: bool = True

    def __init__(self, session: zenoh.Session, settings: NodeSettings) -> None:
        self.session = session
        self.settings = settings
        self.camera = settings.camera
        self.instance = instance_id(self.camera)
        self.counters = Counters()
        self.timings = Timings()
        self._declared: list = []
        self._stopping = False
        self._started = time.monotonic()
        self._warm_after_s: float | None = None  # seconds from start to the first output
        self._input_since: float | None = None  # the first input after the last output seen
        self._outputs_seen = 0
        self._unhealthy_since: float | None = None
        self._metrics_now = threading.Event()  # wakes the monitor to publish the metrics
        self._monitor_stop = threading.Event()
        self._metrics_key = metrics_key(self.camera, self.service, self.instance)
        self._rejections_log = RateLimitedLog(log)
        self._order: dict[str, _StreamOrder] = {}  # per input of take_newest
        self._metrics_pub = self.declare(
            session.declare_publisher(
                self._metrics_key, congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.DATA_LOW
            )
        )
        self.declare(session.declare_queryable(self._metrics_key, self._serve_metrics))
        self.declare(session.declare_queryable(clock_key(self.camera, self.service, self.instance), serve_clock))

    # --- declarations

    def declare(self, entity: E) -> E:
        """Keep a zenoh entity until the node closes (then it is undeclared)."""
        self._declared.append(entity)
        return entity

    def inbox(self, key: str, name: str, *, capacity: int = 1, watched: bool = True) -> Inbox:
        """An :class:`Inbox` fed by a subscriber on ``key``.  Input on a ``watched`` inbox is work
        the node owes an output for (the watchdog); one that is not (lookup's final poses, which
        arrive after its output for their frame) never makes the node degraded."""
        box = Inbox(name, self.counters, capacity=capacity, warming_up=lambda: self.starting)

        def received(sample: zenoh.Sample) -> None:
            box.put(sample.payload.to_bytes())
            if watched and self._input_since is None:
                self._input_since = time.monotonic()

        self.declare(self.session.declare_subscriber(key, received))
        return box

    def publisher(self, key: str) -> zenoh.Publisher:
        """A publisher of pipeline data: reliable, BLOCK congestion control (large messages
        are not lost whole under load; the subscribers' inboxes drop instead), express."""
        return self.declare(
            self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.DATA_HIGH, express=True
            )
        )

    def decode(self, payload: bytes, kind: type[M], source: str) -> M | None:
        """The message in ``payload``, or None after counting and logging why it was rejected.

        A message naming another camera than this node's is rejected too (reason ``camera``).
        """
        try:
            message = decode(payload, kind)
            camera = getattr(message, "camera", self.camera)
            if camera != self.camera:
                raise MessageError("camera", f"for camera {camera!r} on the key of {self.camera!r}")
        except MessageError as exc:
            self.counters.add(f"{source}_rejected")
            self.counters.reject(exc.reason)
            self._rejections_log.warning("%s[%s]: rejected a %s message: %s", self.service, self.camera, source, exc)
            return None
        return message

    def take_newest(self, inbox: Inbox, kind: type[M], source: str, timeout: float) -> M | None:
        """The newest message of a capture stream waiting in ``inbox`` (a message type with
        ``stream`` and ``seq``; every waiting payload is decoded), or None after ``timeout``
        without one.

        Newest wins, by the message's place in its capture stream, not by arrival: a message
        no later in the stream than the last one taken (a duplicate, a reordered or replayed
        old frame) is stale and dropped (``<source>_stale``); one that jumps further ahead than
        the stream could have advanced since (:data:`MAX_SEQ_RATE` frames per second, after
        :data:`SEQ_SLACK`) is rejected (reason ``field``) unless :data:`SEQ_RESYNC` messages in a row
        say so; older valid ones are dropped (``<source>_dropped``).  A message of another
        stream (capture started again) is taken when none of the current one is.  So a flood of
        valid copies of a past message cannot displace the frames that keep coming.
        """
        first = inbox.take(timeout)
        if first is None:
            return None
        candidates = []
        for payload in (first, *inbox.take_all()):
            message = self.decode(payload, kind, source)
            if message is not None:
                candidates.append(message)
        state = self._order.setdefault(source, _StreamOrder())
        chosen, stale, jumped = state.choose(candidates, time.monotonic())
        if stale:
            self.counters.add(f"{source}_stale", stale)
        for _ in range(jumped):
            self.counters.add(f"{source}_rejected")
            self.counters.reject("field")
        if jumped:
            self._rejections_log.warning(
                "%s[%s]: rejected %d %s message(s) whose seq jumps ahead of the stream",
                self.service,
                self.camera,
                jumped,
                source,
            )
        dropped = len(candidates) - stale - jumped - (chosen is not None)
        if dropped:
            self.counters.add(f"{source}_dropped", dropped)
        return chosen

    # --- running

    def stop(self) -> None:
        """Ask :meth:`run` to return (safe from a signal handler: it only sets a flag)."""
        self._stopping = True

    @property
    def stopping(self) -> bool:
        return self._stopping

    @property
    def starting(self) -> bool:
        """Whether the node has produced no output yet."""
        return not self._note_first_output()

    def _note_first_output(self) -> bool:
        """Whether the first output has gone (logging, once, how long it took: the start-up cost)."""
        if self._warm_after_s is None:
            if not any(self.counters.get(name) for name in self.outputs):
                return False
            self._warm_after_s = time.monotonic() - self._started
            self.publish_metrics_soon()
            log.warning("%s[%s]: first output %.1f s after start", self.service, self.camera, self._warm_after_s)
            announce_warm()
        return True

    def step(self, timeout: float) -> None:
        raise NotImplementedError

    def run(self) -> int:
        """Declare the liveliness token and step until stopped; returns the exit code 0."""
        self.declare(self.session.liveliness().declare_token(alive_key(self.service, self.instance)))
        log.info("%s[%s] ready as %s", self.service, self.camera, self.instance)
        log.warning("%s[%s] starting: %s; healthy from its first output", self.service, self.camera, self.warmup)
        # The metrics go out from their own thread: they still say what is wrong when a step hangs.
        monitor = threading.Thread(target=self._monitor, name=f"{self.service}-monitor", daemon=True)
        monitor.start()
        try:
            while not self._stopping:
                if supervisor_gone():
                    log.warning("%s[%s]: the supervisor is gone; stopping", self.service, self.camera)
                    break
                try:
                    self.step(self.step_timeout_s)
                    self._note_first_output()
                except ValueError as exc:  # the library refused a valid message's content: skip it
                    self.counters.add("errors")
                    log.warning("%s[%s]: a message could not be processed: %s", self.service, self.camera, exc)
        finally:
            self._monitor_stop.set()
            monitor.join()
        return 0

    #: How often the monitor thread looks at the node (seconds).
    _MONITOR_S = 0.1

    def _monitor(self) -> None:
        """Publish the metrics each period (at once when asked) and watch the node's health:
        under a supervisor, exit when it stays unhealthy ``restart_after_s`` (a hung step
        cannot end the process itself; the supervisor restarts it)."""
        next_metrics = time.monotonic()
        was_unhealthy = False
        while not self._monitor_stop.is_set():
            now = time.monotonic()
            outputs = sum(self.counters.get(name) for name in self.outputs)
            if outputs != self._outputs_seen:
                self._outputs_seen, self._input_since = outputs, None
            problems = self.problems() + self._watchdog_problems(now)
            if bool(problems) != was_unhealthy:
                was_unhealthy = bool(problems)
                self._unhealthy_since = now if problems else None
                next_metrics = now
                if problems:
                    log.warning("%s[%s] unhealthy: %s", self.service, self.camera, "; ".join(problems))
                else:
                    log.warning("%s[%s] healthy again", self.service, self.camera)
            if self._metrics_now.is_set() or now >= next_metrics:
                self._metrics_now.clear()
                self._metrics_pub.put(encode(self.metrics()))
                next_metrics = now + self.settings.metrics_period_s
            if (
                self._unhealthy_since is not None
                and now - self._unhealthy_since > self.settings.restart_after_s
                and supervised()
            ):
                log.error(
                    "%s[%s]: unhealthy for %.1f s (%s); exiting for the supervisor to restart it",
                    self.service,
                    self.camera,
                    now - self._unhealthy_since,
                    "; ".join(problems),
                )
                logging.shutdown()
                os._exit(EXIT_UNHEALTHY)  # the main thread may hang: no clean-up to wait for
            self._metrics_now.wait(self._MONITOR_S)

    def _watchdog_problems(self, now: float) -> list[str]:
        """``degraded: ...`` when input has waited ``watchdog_s`` without an output (a warm node
        that is not :meth:`busy`)."""
        since = self._input_since
        if not self.watchdog or since is None or now - since <= self.settings.watchdog_s or self.starting:
            return []
        if self.busy() is not None:
            return []
        return [f"degraded: input but no output for {now - since:.1f} s"]

    def busy(self) -> str | None:
        """What keeps the node from its output now that is not a fault (a subclass may say,
        e.g. a kernel compiling), or None; the watchdog lets it be."""
        return None

    def problems(self) -> list[str]:
        """Why this instance is unhealthy right now (empty: healthy); carried by the metrics.

        A subclass that can tell (capture: its camera stopped delivering frames) overrides
        it, and calls :meth:`publish_metrics_soon` when the answer changes.
        """
        return []

    def publish_metrics_soon(self) -> None:
        """Publish the metrics now rather than at the next period (from any thread)."""
        self._metrics_now.set()

    def metrics(self) -> MetricsMessage:
        counts, rejected = self.counters.snapshot()
        return MetricsMessage(
            service=self.service,
            instance=self.instance,
            camera=self.camera,
            pid=os.getpid(),
            uptime_s=time.monotonic() - self._started,
            counters=counts,
            rejected=rejected,
            timings_ms=self.timings.summary(),
            problems=tuple(self.problems() + self._watchdog_problems(time.monotonic())),
            starting=f"no output yet after {time.monotonic() - self._started:.0f} s: {self.warmup}"
            if self.starting
            else "",
        )

    def _serve_metrics(self, query: zenoh.Query) -> None:
        query.reply(self._metrics_key, encode(self.metrics()))

    def close(self) -> None:
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except zenoh.ZError:  # the session is closed already
                pass
        self._declared.clear()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_node(
    make_node: Callable[[zenoh.Session], ServiceNode], bus: BusSettings, *, warm_up: Callable[[], object] | None = None
) -> int:
    """Open a session, build the node, run it until SIGINT or SIGTERM, close everything.

    ``make_node(session)`` builds the node (loading models may take a while: the token is
    only declared once it runs).  A standby process first runs ``warm_up`` and waits to be
    promoted (:func:`await_promotion`; 0 when it is not).
    """
    import signal

    if not await_promotion(warm_up):
        return 0
    with open_session(bus) as session:
        node = make_node(session)
        with node:

            def handle(signum: int, frame: FrameType | None) -> None:
                node.stop()

            previous = {s: signal.signal(s, handle) for s in (signal.SIGINT, signal.SIGTERM)}
            try:
                return node.run()
            finally:
                for s, h in previous.items():
                    signal.signal(s, h)


def query_metrics(
    session: zenoh.Session, camera: str = "*", service: str = "*", *, timeout: float = 2.0
) -> list[MetricsMessage]:
    """The current metrics of every matching service instance (those that answer in time)."""
    found = []
    for reply in session.get(metrics_key(camera, service), timeout=timeout):
        if reply.ok is not None:
            try:
                found.append(decode(reply.ok.payload.to_bytes(), MetricsMessage))
            except MessageError as exc:
                log.warning("ignored a metrics reply: %s", exc)
    return found


def alive_instances(
    session: zenoh.Session, service: str = "*", *, camera: str | None = None, timeout: float = 1.0
) -> list[tuple[str, str]]:
    """(service, instance) of every liveliness token present (of one camera's instances)."""
    found = []
    instances = "*" if camera is None else camera_instances(camera)
    for reply in session.liveliness().get(alive_key(service, instances), timeout=timeout):
        if reply.ok is not None:
            parts = str(reply.ok.key_expr).split("/")
            found.append((parts[2], parts[3]))
    return found


# ----------------------------------------------------------------------------- clocks


def serve_clock(query: zenoh.Query) -> None:
    """Answer a clock query with this host's wall clock: Unix ns, int64 little-endian."""
    query.reply(query.key_expr, struct.pack("<q", time.time_ns()))


class ClockOffset:
    """How far a remote service's wall clock is ahead of this host's (ns), measured as NTP does.

    A latency between two hosts is a difference of two wall clocks; this offset turns a time of
    this host into one of the remote's (``time.time_ns() + offset_ns``).  Each measurement takes
    ``samples`` round trips to the remote's clock queryable (:func:`clock_key`) and keeps the one
    with the shortest round trip (t0 asked, the remote answered r, t1 answered here: offset
    ``r - (t0 + t1) / 2``, within half that round trip).  An offset no larger than half its round
    trip cannot be told from zero and counts as zero (one host: no noise added).  Measured on a
    thread of its own, at once and every ``period_s`` (and when :meth:`refresh` asks: a new
    stream may come from another host); ``offset_ns`` is 0 until a remote answers.  Declared on
    ``node``, it stops when the node closes.  Zenoh's timestamps would not do: the hybrid logical
    clock orders events but does not synchronise clocks (a receiver's clock is pulled forward to
    a sender's that runs ahead, never measured against it).
    """

    def __init__(self, node: ServiceNode, service: str, *, samples: int = 5, period_s: float = 10.0) -> None:
        self.key = clock_key(node.camera, service)
        self.offset_ns = 0
        self.round_trip_ns: int | None = None
        self._session = node.session
        self._samples = samples
        self._period_s = period_s
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"clock-{service}", daemon=True)
        node.declare(self)
        self._thread.start()

    def measure(self) -> tuple[int, int] | None:
        """(offset, round trip) in ns of the best of ``samples`` round trips, or None when nobody answers."""
        best: tuple[int, int] | None = None
        for _ in range(self._samples):
            t0 = time.time_ns()
            remote = next((r.ok.payload.to_bytes() for r in self._session.get(self.key, timeout=1.0) if r.ok), None)
            t1 = time.time_ns()
            if remote is None or len(remote) != 8:
                continue
            (at,) = struct.unpack("<q", remote)
            if best is None or t1 - t0 < best[1]:
                best = (at - (t0 + t1) // 2, t1 - t0)
        return best

    def refresh(self) -> None:
        """Measure again now (from any thread)."""
        self._wake.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                found = self.measure()
            except zenoh.ZError:  # the session closes
                return
            if found is not None:
                offset, self.round_trip_ns = found
                self.offset_ns = offset if abs(offset) > self.round_trip_ns // 2 else 0
                if self.offset_ns:
                    log.info("the clock of %s is %+.1f ms from this host's", self.key, self.offset_ns / 1e6)
            self._wake.wait(self._period_s if found is not None else 1.0)
            self._wake.clear()

    def undeclare(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=5.0)


class AliveSet:
    """The live instances of one service for one camera, kept up to date by a liveliness
    subscriber of ``node`` (with history: the instances present at declaration count)."""

    def __init__(self, node: ServiceNode, service: str, camera: str) -> None:
        self.service = service
        self.camera = camera
        self.instances: set[str] = set()
        self._changed_cond = threading.Condition()
        node.declare(
            node.session.liveliness().declare_subscriber(
                alive_key(service, camera_instances(camera)), self._changed, history=True
            )
        )

    def _changed(self, sample: zenoh.Sample) -> None:
        instance = str(sample.key_expr).rsplit("/", 1)[-1]
        up = sample.kind == zenoh.SampleKind.PUT
        with self._changed_cond:
            (self.instances.add if up else self.instances.discard)(instance)
            self._changed_cond.notify_all()
        log.info("%s[%s] %s: %s", self.service, self.camera, "up" if up else "gone", instance)

    def wait(self, timeout: float) -> bool:
        """Whether an instance is (or comes) up within ``timeout`` seconds."""
        with self._changed_cond:
            return bool(self._changed_cond.wait_for(lambda: self.instances, timeout))

    def __bool__(self) -> bool:
        with self._changed_cond:
            return bool(self.instances)
