"""Run services as separate processes, restart those that die, stop them all cleanly.

Each service is a fresh interpreter (``python -m depthpose.cli service NAME ...``), spawned,
never forked from a process holding a zenoh session.  A child runs in its own session (so
Ctrl-C reaches the supervisor, which then stops the children in order) and stops by itself
when the supervisor is gone (:data:`depthpose.bus.SUPERVISOR_ENV`).

A child that exits while the supervisor runs is restarted after a back-off that doubles
with each failure in a row (``initial_s`` up to ``max_s``) and starts over once a child has
run ``stable_s`` seconds; every restart is logged and counted.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from depthpose.bus import SUPERVISOR_ENV

log = logging.getLogger(__name__)

#: Thread pools of a child, unless the environment sets them: one thread each.  The pipeline
#: runs in parallel across processes; BLAS or numba pools in every one of them would only
#: contend for the same cores (and spin while waiting).
CHILD_THREAD_ENV: dict[str, str] = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
}


@dataclass(frozen=True)
class Backoff:
    """Restart delays: ``initial_s * 2**(failures - 1)``, at most ``max_s``."""

    #: The first restart of a child that ran stably: soon, since a killed stage is missed at
    #: once (bench faults: poses back 2.5-3.1 s after a SIGKILL with 0.5 s here and a 0.2 s
    #: poll); a crash loop still backs off, doubling.
    initial_s: float = 0.1
    max_s: float = 10.0
    #: A child that ran this long has not failed in a row: the delay starts over.
    stable_s: float = 10.0

    def delay(self, failures: int) -> float:
        return min(self.max_s, self.initial_s * 2 ** max(0, failures - 1))


@dataclass(frozen=True)
class ServiceSpec:
    """A child process: its name in logs and its command line."""

    name: str
    argv: tuple[str, ...]


def depthpose_argv(*args: str, data_dir: str | os.PathLike | None = None, verbose: int = 0) -> tuple[str, ...]:
    """The command line running ``depthpose ARGS...`` in this interpreter."""
    argv = [sys.executable, "-m", "depthpose.cli"]
    if data_dir is not None:
        argv += ["--data", str(data_dir)]
    argv += ["-v"] * verbose
    return (*argv, *args)


class _Child:
    def __init__(self, spec: ServiceSpec) -> None:
        self.spec = spec
        self.process: subprocess.Popen | None = None
        self.started = 0.0
        self.failures = 0  # exits in a row, each before running stable_s
        self.restarts = 0
        self.restart_at: float | None = None


class Supervisor:
    """Starts, watches and stops a set of service processes.

    Parameters
    ----------
    specs : sequence of ServiceSpec
        In start order; they are stopped in reverse order.
    backoff : Backoff
    stop_timeout_s : float
        How long a child may take to stop on SIGTERM before it is killed.
    log_dir : path, optional
        Append each child's output to ``<log_dir>/<name>.log`` (default: inherit ours).
    env : mapping, optional
        The children's environment (default ours), plus :data:`SUPERVISOR_ENV` and the
        thread-pool sizes of :data:`CHILD_THREAD_ENV` it does not set.
    """

    def __init__(
        self,
        specs: Sequence[ServiceSpec],
        *,
        backoff: Backoff = Backoff(),
        stop_timeout_s: float = 5.0,
        log_dir: Path | None = None,
        env: dict[str, str] | None = None,
    ) -> None:
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ValueError(f"service names must be unique, got {names}")
        self.backoff = backoff
        self.stop_timeout_s = stop_timeout_s
        self.log_dir = log_dir
        self.env = {**CHILD_THREAD_ENV, **(os.environ if env is None else env), SUPERVISOR_ENV: str(os.getpid())}
        self._children: dict[str, _Child] = {s.name: _Child(s) for s in specs}
        self._stopping = False
        self._lock = threading.RLock()  # run() may poll on one thread while another adds or removes

    # --- inspection

    @property
    def restarts(self) -> dict[str, int]:
        """Restarts per service so far."""
        with self._lock:
            return {name: c.restarts for name, c in self._children.items()}

    def pids(self) -> dict[str, int | None]:
        """The pid of every running child (None while it waits for a restart)."""
        with self._lock:
            return {
                name: c.process.pid if c.process and c.process.poll() is None else None
                for name, c in self._children.items()
            }

    # --- control

    def start(self) -> None:
        with self._lock:
            for child in self._children.values():
                self._spawn(child)

    def add(self, spec: ServiceSpec) -> None:
        """Start one more child (a name not in use)."""
        with self._lock:
            if spec.name in self._children:
                raise ValueError(f"a service {spec.name!r} runs already")
            child = self._children[spec.name] = _Child(spec)
            self._spawn(child)

    def remove(self, name: str) -> int | None:
        """Stop one child and forget it; returns its exit code."""
        with self._lock:
            child = self._children.pop(name)
            return self._terminate([child]).get(name)

    def _spawn(self, child: _Child) -> None:
        output = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            output = open(self.log_dir / f"{child.spec.name}.log", "ab")
        try:
            child.process = subprocess.Popen(
                child.spec.argv,
                env=self.env,
                stdin=subprocess.DEVNULL,
                stdout=output,
                stderr=subprocess.STDOUT if output else None,
                start_new_session=True,
            )
        finally:
            if output is not None:
                output.close()
        child.started = time.monotonic()
        child.restart_at = None
        log.info("started %s (pid %d)", child.spec.name, child.process.pid)

    def poll(self) -> None:
        """Notice exited children and restart those whose back-off is over."""
        with self._lock:
            self._poll(time.monotonic())

    def _poll(self, now: float) -> None:
        for child in self._children.values():
            if child.restart_at is not None:
                if now >= child.restart_at:
                    child.restarts += 1
                    self._spawn(child)
                continue
            code = child.process.poll()
            if code is None or self._stopping:
                continue
            ran = now - child.started
            child.failures = 1 if ran >= self.backoff.stable_s else child.failures + 1
            delay = self.backoff.delay(child.failures)
            child.restart_at = now + delay
            how = f"signal {-code}" if code < 0 else f"code {code}"
            log.warning(
                "%s (pid %d) exited with %s after %.1f s; restart %d in %.1f s",
                child.spec.name,
                child.process.pid,
                how,
                ran,
                child.restarts + 1,
                delay,
            )

    def run(self, should_stop: Callable[[], bool], *, period_s: float = 0.05) -> None:
        """Poll every ``period_s`` until ``should_stop()``."""
        while not should_stop():
            self.poll()
            time.sleep(period_s)

    def stop(self) -> dict[str, int | None]:
        """Stop every child (SIGTERM, then SIGKILL after ``stop_timeout_s``); their exit codes."""
        with self._lock:
            self._stopping = True
            return self._terminate(list(self._children.values())[::-1])

    def _terminate(self, children: list[_Child]) -> dict[str, int | None]:
        running = [c for c in children if c.process is not None and c.process.poll() is None]
        for child in running:
            child.process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + self.stop_timeout_s
        for child in running:
            try:
                child.process.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning(
                    "%s (pid %d) did not stop within %.0f s; killing it",
                    child.spec.name,
                    child.process.pid,
                    self.stop_timeout_s,
                )
                child.process.kill()
                child.process.wait()
        return {c.spec.name: (c.process.returncode if c.process else None) for c in children}

    def __enter__(self) -> Supervisor:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
