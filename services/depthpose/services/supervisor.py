"""Run services as separate processes, restart those that die, stop them all cleanly.

Each service is a fresh interpreter (``python -m depthpose.cli service NAME ...``), spawned,
never forked from a process holding a zenoh session.  A child runs in its own session (so
Ctrl-C reaches the supervisor, which then stops the children in order) and stops by itself
when the supervisor is gone (:data:`depthpose.bus.SUPERVISOR_ENV`).

A child that exits while the supervisor runs is restarted after a back-off that doubles
with each failure in a row (``initial_s`` up to ``max_s``) and starts over once a child has
run ``stable_s`` seconds; every restart is logged and counted.

A child whose spec asks for a *standby* has a second process started beside it, once the child
has produced its first output (:func:`depthpose.bus.announce_warm`; at most
:data:`STANDBY_FALLBACK_S` after its start: two processes compiling the same kernels on an empty
cache made the first pose 43 % later), that does its imports, loads its models, runs its kernels
once and then waits (:func:`depthpose.bus.await_promotion`).  When the child exits, its restart promotes the
standby (a line on its stdin) instead of starting a new interpreter, and a new standby is
started :data:`STANDBY_DELAY_S` later (not at once: it would take the promoted process's CPU
while that one starts); one standby warms up at a time.  A killed stage is then back in the
time of a session and a frame, not of a start (``bench faults``: docs/services.md).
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

from depthpose.bus import STANDBY_ENV, SUPERVISOR_ENV, WARM_ENV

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


#: A new standby is started this long after its predecessor was promoted (seconds), or after
#: a standby died (then doubling, as a child's back-off).
STANDBY_DELAY_S = 2.0
#: A child's first standby starts when the child says it is warm, or this long after its start.
STANDBY_FALLBACK_S = 60.0


@dataclass(frozen=True)
class ServiceSpec:
    """A child process: its name in logs, its command line, and whether it has a standby."""

    name: str
    argv: tuple[str, ...]
    standby: bool = False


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
        self.standby: subprocess.Popen | None = None  # waiting to be promoted (spec.standby)
        self.standby_ready: int | None = None  # the pipe on which the standby says it is ready; None: it did
        self.standby_at: float | None = None  # when to start the next standby
        self.standby_failures = 0  # standbys that died in a row
        self.warm: int | None = None  # the pipe on which the child says it is warm; None: it did, or none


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

    def standby_pids(self) -> dict[str, int]:
        """The pid of every child's standby that waits now."""
        with self._lock:
            return {name: c.standby.pid for name, c in self._children.items() if c.standby and c.standby.poll() is None}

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

    def _popen(self, child: _Child, *, ready_fd: int | None = None, warm_fd: int | None = None) -> subprocess.Popen:
        """The child's process; a standby's (stdin a pipe) when given ``ready_fd``, the write end
        of the pipe on which it says that it is ready; ``warm_fd``: the one on which a child says
        that it produced its first output."""
        output = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            output = open(self.log_dir / f"{child.spec.name}.log", "ab")
        try:
            return subprocess.Popen(
                child.spec.argv,
                env={
                    **self.env,
                    **({} if ready_fd is None else {STANDBY_ENV: str(ready_fd)}),
                    **({} if warm_fd is None else {WARM_ENV: str(warm_fd)}),
                },
                stdin=subprocess.DEVNULL if ready_fd is None else subprocess.PIPE,
                stdout=output,
                stderr=subprocess.STDOUT if output else None,
                start_new_session=True,
                pass_fds=tuple(fd for fd in (ready_fd, warm_fd) if fd is not None),
            )
        finally:
            if output is not None:
                output.close()

    def _popen_signalling(self, child: _Child, *, standby: bool) -> tuple[subprocess.Popen, int]:
        """The child's process (a standby's when ``standby``) with a pipe on which it says that it
        is ready (a standby) or warm (a child); the pipe's non-blocking read end."""
        read_end, write_end = os.pipe()
        try:
            process = self._popen(child, ready_fd=write_end) if standby else self._popen(child, warm_fd=write_end)
        except BaseException:
            os.close(read_end)
            raise
        finally:
            os.close(write_end)
        os.set_blocking(read_end, False)
        return process, read_end

    def _spawn(self, child: _Child) -> None:
        if not child.spec.standby:
            child.process = self._popen(child)
        else:  # it will say when it is warm: then its standby starts
            self._close_warm(child)
            child.process, child.warm = self._popen_signalling(child, standby=False)
        child.started = time.monotonic()
        child.restart_at = None
        log.info("started %s (pid %d)", child.spec.name, child.process.pid)

    def _spawn_standby(self, child: _Child) -> None:
        self._close_ready(child)
        child.standby, child.standby_ready = self._popen_signalling(child, standby=True)
        child.standby_at = None
        log.info("started a standby of %s (pid %d)", child.spec.name, child.standby.pid)

    @staticmethod
    def _close_warm(child: _Child) -> None:
        if child.warm is not None:
            os.close(child.warm)
            child.warm = None

    @staticmethod
    def _close_ready(child: _Child) -> None:
        if child.standby_ready is not None:
            os.close(child.standby_ready)
            child.standby_ready = None

    @staticmethod
    def _said(fd: int | None) -> bool:
        """Whether a line came on the pipe ``fd`` (non-blocking)."""
        if fd is None:
            return False
        try:
            return bool(os.read(fd, 64))
        except BlockingIOError:
            return False
        except OSError:
            return True

    def standbys_ready(self) -> bool:
        """Whether every child that has standbys has one that is ready (warmed up, waiting)."""
        with self._lock:
            for child in self._children.values():
                if child.spec.standby:
                    self._watch_standby(child, time.monotonic())
                    if child.standby is None or child.standby_ready is not None:
                        return False
            return True

    def _restart(self, child: _Child, now: float) -> None:
        """Promote the child's standby if one waits, else start a new process."""
        self._close_ready(child)
        standby, child.standby = child.standby, None
        if standby is not None and standby.poll() is None and standby.stdin is not None:
            try:
                standby.stdin.write(b"go\n")
                standby.stdin.flush()
            except OSError:  # it died just now
                standby = None
            if standby is not None:
                self._close_warm(child)  # a promoted standby is warm
                child.process, child.started, child.restart_at = standby, now, None
                child.standby_at = now + STANDBY_DELAY_S
                log.info("promoted the standby of %s (pid %d)", child.spec.name, standby.pid)
                return
        self._spawn(child)  # its standby follows once it is warm

    def poll(self) -> None:
        """Notice exited children and restart those whose back-off is over."""
        with self._lock:
            self._poll(time.monotonic())

    def _poll(self, now: float) -> None:
        for child in self._children.values():
            self._watch_standby(child, now)
            if child.restart_at is not None:
                if now >= child.restart_at:
                    child.restarts += 1
                    self._restart(child, now)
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

    def _watch_standby(self, child: _Child, now: float) -> None:
        """A standby that died is noted (and replaced after a back-off); one that is due is started."""
        if self._stopping or not child.spec.standby:
            return
        if self._said(child.standby_ready):  # the standby is ready
            self._close_ready(child)
        if child.standby is not None and (code := child.standby.poll()) is not None:
            child.standby_failures += 1
            delay = self.backoff.max_s if child.standby_failures > 3 else STANDBY_DELAY_S * 2**child.standby_failures
            log.warning(
                "the standby of %s (pid %d) exited with code %s; another in %.0f s",
                child.spec.name,
                child.standby.pid,
                code,
                delay,
            )
            self._close_ready(child)
            child.standby, child.standby_at = None, now + delay
        elif child.standby is not None and now - child.started >= self.backoff.stable_s:
            child.standby_failures = 0
        if child.standby is None and child.standby_at is None and child.restart_at is None:
            if self._said(child.warm) or now - child.started >= STANDBY_FALLBACK_S:
                self._close_warm(child)
                child.standby_at = now  # the child is warm (or has had its time): its standby now
        warming = any(c.standby is not None and c.standby_ready is not None for c in self._children.values())
        if child.standby is None and child.standby_at is not None and now >= child.standby_at and not warming:
            self._spawn_standby(child)  # one standby warms up at a time: each takes a core for a while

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
        for child in children:  # a standby's stdin closed: it exits (await_promotion)
            if child.standby is not None:
                if child.standby.stdin is not None:
                    child.standby.stdin.close()
                child.standby.terminate()
            self._close_ready(child)
            self._close_warm(child)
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
        for child in children:
            if child.standby is not None:
                try:
                    child.standby.wait(timeout=self.stop_timeout_s)
                except subprocess.TimeoutExpired:
                    child.standby.kill()
                    child.standby.wait()
                child.standby = None
        return {c.spec.name: (c.process.returncode if c.process else None) for c in children}

    def __enter__(self) -> Supervisor:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
