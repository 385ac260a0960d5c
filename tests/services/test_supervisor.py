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


#: A child with a standby's wait (depthpose.bus.await_promotion): it writes "standby <pid>" to the
#: file of its argument when it waits, "<pid>" once it runs (promoted, or started as no standby)
#: and then says it is warm (its standby may start), and exits 0 when its stdin closes unpromoted.
WAITER = (
    "import os, signal, sys, time\n"
    "signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))\n"
    "from depthpose import bus\n"
    "def ready():\n"
    "    open(sys.argv[1], 'a').write(f'standby {os.getpid()}\\n')\n"
    "if not bus.await_promotion(ready):\n"
    "    sys.exit(0)\n"
    "open(sys.argv[1], 'a').write(f'{os.getpid()}\\n')\n"
    "bus.announce_warm()\n"
    "time.sleep(600)\n"
)


def _lines(path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


def test_a_killed_child_with_a_standby_is_replaced_by_it_and_a_new_standby_follows(caplog, tmp_path, monkeypatch):
    """Once the child says it is warm a standby starts, warms up and waits (none before: two
    processes compiling at once slow a first start); a SIGKILL of the child promotes it (no new interpreter:
    the new pid is the standby's, running at the next poll), counted as a restart, and another
    standby is started STANDBY_DELAY_S later; stop ends the standby too."""
    import depthpose.services.supervisor as supervisor_module

    monkeypatch.setattr(supervisor_module, "STANDBY_DELAY_S", 0.2)
    caplog.set_level(logging.INFO, "depthpose.services.supervisor")
    log = tmp_path / "w"
    spec = ServiceSpec("w", (sys.executable, "-c", WAITER, str(log)), standby=True)
    supervisor = Supervisor([spec], backoff=Backoff(initial_s=0.05))
    with supervisor:
        wait_until(supervisor.standbys_ready, 20.0, "the standby ready")
        first, standby = supervisor.pids()["w"], supervisor.standby_pids()["w"]
        wait_until(lambda: len(_lines(log)) == 2, 20.0, "the child running and its standby waiting")
        assert sorted(_lines(log)) == sorted([str(first), f"standby {standby}"])
        os.kill(first, signal.SIGKILL)
        wait_until(lambda: supervisor.poll() or supervisor.pids()["w"] == standby, 5.0, "the standby promoted")
        wait_until(lambda: str(standby) in _lines(log), 5.0, "the promoted standby running")
        assert supervisor.restarts == {"w": 1} and not supervisor.standbys_ready()  # none until the next is
        wait_until(lambda: supervisor.poll() or supervisor.standby_pids().get("w"), 20.0, "a new standby")
        wait_until(supervisor.standbys_ready, 20.0, "the new standby ready")
        second = supervisor.standby_pids()["w"]
        wait_until(lambda: f"standby {second}" in _lines(log), 20.0, "the new standby waiting")
        assert second not in (first, standby)
    assert f"promoted the standby of w (pid {standby})" in caplog.text
    for pid in (standby, second):
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)  # stopped and reaped


def test_a_standby_that_dies_is_replaced_after_a_delay_and_never_promoted(caplog, tmp_path, monkeypatch):
    import depthpose.services.supervisor as supervisor_module

    monkeypatch.setattr(supervisor_module, "STANDBY_DELAY_S", 0.1)
    caplog.set_level(logging.INFO, "depthpose.services.supervisor")
    log = tmp_path / "w"
    supervisor = Supervisor(
        [ServiceSpec("w", (sys.executable, "-c", WAITER, str(log)), standby=True)], backoff=Backoff(initial_s=0.05)
    )
    with supervisor:
        wait_until(lambda: supervisor.poll() or len(_lines(log)) == 2, 20.0, "the child warm and its standby waiting")
        first, standby = supervisor.pids()["w"], supervisor.standby_pids()["w"]
        os.kill(standby, signal.SIGKILL)
        wait_until(lambda: supervisor.poll() or "the standby of w" in caplog.text, 5.0, "the dead standby noticed")
        os.kill(first, signal.SIGKILL)  # no standby waits now: a fresh process
        wait_until(lambda: supervisor.poll() or supervisor.pids()["w"] not in (None, first), 5.0, "a restart")
        assert supervisor.pids()["w"] != standby and supervisor.restarts == {"w": 1}
        wait_until(lambda: supervisor.poll() or supervisor.standby_pids().get("w"), 20.0, "a new standby")
    assert f"the standby of w (pid {standby}) exited with code -9" in caplog.text


def test_without_a_supervisor_await_promotion_returns_at_once(monkeypatch):
    from depthpose import bus

    monkeypatch.delenv(bus.STANDBY_ENV, raising=False)
    called = []
    assert bus.await_promotion(lambda: called.append(1)) is True and not called  # no warm-up either
