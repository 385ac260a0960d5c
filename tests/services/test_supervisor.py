"""The supervisor on stand-in children: restarts with back-off, counted, and a clean stop."""

from __future__ import annotations

import logging
import os
import signal
import sys

import pytest
from service_harness import wait_until

from depthpose.bus import SUPERVISOR_ENV
from depthpose.services.supervisor import Backoff, ServiceSpec, Supervisor

#: A child that runs until told to stop, checks whose child it is, and appends its pid to
#: the file named by its argument once its SIGTERM handler is in place.
SLEEPER = (
    "import os, signal, sys, time\n"
    "signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))\n"
    f"assert os.environ['{SUPERVISOR_ENV}'] == str(os.getppid())\n"
    "open(sys.argv[1], 'a').write(f'{os.getpid()}\\n')\n"
    "time.sleep(600)\n"
)
#: A child that ignores SIGTERM (the supervisor must kill it).
STUBBORN = SLEEPER.replace("lambda *a: sys.exit(0)", "signal.SIG_IGN")


def _spec(name: str, code: str, ready) -> ServiceSpec:
    return ServiceSpec(name, (sys.executable, "-c", code, str(ready)))


def _ready(path) -> set[int]:
    return {int(line) for line in path.read_text().split()} if path.exists() else set()


def test_backoff_doubles_up_to_its_maximum():
    b = Backoff(initial_s=0.5, max_s=3.0)
    assert [b.delay(n) for n in (1, 2, 3, 4, 5)] == [0.5, 1.0, 2.0, 3.0, 3.0]


def test_a_killed_child_is_restarted_after_its_backoff_and_counted(caplog, tmp_path):
    caplog.set_level(logging.INFO, "depthpose.services.supervisor")
    supervisor = Supervisor(
        [_spec("a", SLEEPER, tmp_path / "a"), _spec("b", SLEEPER, tmp_path / "b")],
        backoff=Backoff(initial_s=0.2, max_s=1.0),
    )
    with supervisor:
        first = supervisor.pids()
        os.kill(first["a"], signal.SIGKILL)

        def restarted():
            supervisor.poll()
            pid = supervisor.pids()["a"]
            return pid is not None and pid != first["a"]

        wait_until(restarted, 10.0, "a restart of a")
        assert supervisor.restarts == {"a": 1, "b": 0} and supervisor.pids()["b"] == first["b"]
        os.kill(supervisor.pids()["a"], signal.SIGKILL)  # a second failure in a row: a longer delay
        wait_until(lambda: supervisor.poll() or supervisor.restarts["a"] == 2, 10.0, "a second restart")
        pids = supervisor.pids()
    assert f"a (pid {first['a']}) exited with signal 9" in caplog.text
    assert "restart 1 in 0.2 s" in caplog.text and "restart 2 in 0.4 s" in caplog.text
    for pid in pids.values():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)  # stopped and reaped


def test_stop_terminates_every_child_and_kills_one_that_ignores_sigterm(caplog, tmp_path):
    ready = tmp_path / "ready"
    supervisor = Supervisor([_spec("polite", SLEEPER, ready), _spec("stubborn", STUBBORN, ready)], stop_timeout_s=1.0)
    supervisor.start()
    wait_until(lambda: _ready(ready) == set(supervisor.pids().values()), 10.0, "both children ready")
    codes = supervisor.stop()
    assert codes["polite"] == 0 and codes["stubborn"] == -signal.SIGKILL
    assert "stubborn" in caplog.text and "killing it" in caplog.text
    supervisor.poll()  # no restarts once stopping
    assert supervisor.restarts == {"polite": 0, "stubborn": 0}
