"""A wrong ``--connect`` never hangs: every zenoh client gives up in one line, and signals end it.

Each command runs as its own process against a loopback port nobody listens on (or an unknown
host): it must exit 1 within 5 s with one line that names the endpoint and the flag to change.
A running ``watch`` (with a router, or still waiting for one) ends within 2 s of SIGTERM; a
service run by hand waits for its router, says so in a log line, and ends on SIGTERM.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from service_harness import free_port

from depthpose import bus
from depthpose.client import PoseSubscriber
from depthpose.services.supervisor import depthpose_argv

EXAMPLE = Path(__file__).parents[2] / "examples" / "print_skeleton.py"
#: A command with a wrong endpoint must have ended by then, interpreter start-up included.
GIVE_UP_S = 5.0


def closed_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def run_timed(argv: tuple[str, ...] | list[str]) -> tuple[subprocess.CompletedProcess, float]:
    start = time.monotonic()
    run = subprocess.run(argv, capture_output=True, text=True, timeout=30, stdin=subprocess.DEVNULL)
    return run, time.monotonic() - start


def assert_gave_up(run: subprocess.CompletedProcess, seconds: float, endpoint: str, flag: str) -> None:
    assert seconds < GIVE_UP_S, (seconds, run.stderr)
    assert run.returncode == 1, run.stderr
    (line,) = run.stderr.splitlines()  # one line, no traceback
    assert f"no zenoh router answered at {endpoint} within 1 s" in line and flag in line, line


@pytest.mark.parametrize(
    "command",
    [
        ("watch", "--connect-timeout", "1"),
        ("osc", "--target", "127.0.0.1:9", "--connect-timeout", "1"),
        ("service", "lookup", "--connect-timeout", "1"),
        ("health", "capture", "--timeout", "1"),
    ],
    ids=lambda c: c[0],
)
def test_a_command_with_a_closed_port_gives_up_in_one_line(command, data_dir, small_db):
    endpoint = closed_endpoint()
    extra = ("--db", str(small_db)) if command[:2] == ("service", "lookup") else ()
    run, seconds = run_timed(depthpose_argv(*command, *extra, "--connect", endpoint, data_dir=data_dir))
    assert_gave_up(run, seconds, endpoint, "--connect")
    assert ("--timeout" if command[0] == "health" else "--connect-timeout") in run.stderr


def test_an_unknown_host_gives_up_in_one_line():
    endpoint = "tcp/no-such-host.invalid:7447"
    run, seconds = run_timed(depthpose_argv("watch", "--connect", endpoint, "--connect-timeout", "1"))
    assert_gave_up(run, seconds, endpoint, "--connect")


def test_the_example_gives_up_in_one_line():
    endpoint = closed_endpoint()
    run, seconds = run_timed([sys.executable, str(EXAMPLE), "--connect", endpoint, "--connect-timeout", "1"])
    assert_gave_up(run, seconds, endpoint, "--connect")


def test_the_default_wait_is_3_s(capsys):
    from depthpose.cli import main

    endpoint = closed_endpoint()
    start = time.monotonic()
    assert main(["watch", "--connect", endpoint]) == 1
    assert 2.5 < time.monotonic() - start < GIVE_UP_S
    assert f"no zenoh router answered at {endpoint} within 3 s" in capsys.readouterr().err


def test_the_client_library_raises_a_connection_error_naming_the_endpoint():
    endpoint = closed_endpoint()
    start = time.monotonic()
    with pytest.raises(ConnectionError, match=f"no zenoh router answered at {endpoint} within 0.5 s") as error:
        PoseSubscriber("cam0", connect=[endpoint], connect_timeout=0.5)
    assert time.monotonic() - start < 3.0
    assert isinstance(error.value, bus.NoRouterError) and "`connect_timeout`" in str(error.value)


def wait_for_line(process: subprocess.Popen, text: str, timeout: float) -> str:
    """Lines of ``process``'s output until one holds ``text`` (fails after ``timeout``)."""
    assert process.stdout is not None
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        seen.append(line)
        if text in line:
            return line
        if not line and process.poll() is not None:
            break
    raise AssertionError(f"no line with {text!r} within {timeout:.0f} s; got {''.join(seen)!r}")


def stopped_within(process: subprocess.Popen, sig: int, seconds: float) -> int:
    start = time.monotonic()
    process.send_signal(sig)
    try:
        code = process.wait(timeout=10)
    finally:
        if process.poll() is None:
            process.kill()
    assert time.monotonic() - start < seconds, f"ended {time.monotonic() - start:.1f} s after the signal"
    return code


def started(*args: str, data_dir: Path | None = None) -> subprocess.Popen:
    return subprocess.Popen(
        depthpose_argv(*args, data_dir=data_dir),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def test_sigterm_ends_a_running_watch_within_2_s():
    endpoint = closed_endpoint()
    with bus.open_session(bus.BusSettings.router(listen=(endpoint,))):
        watch = started("watch", "--connect", endpoint)
        wait_for_line(watch, "live: ", 30.0)  # connected, watching
        assert stopped_within(watch, signal.SIGTERM, 2.0) == 0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_ends_a_watch_still_waiting_for_its_router_within_2_s(sig):
    watch = started("-v", "watch", "--connect", closed_endpoint(), "--connect-timeout", "60")
    wait_for_line(watch, "connecting to the zenoh router", 60.0)  # past start-up (slow on a loaded machine)
    time.sleep(0.5)  # and waiting in zenoh's open
    assert watch.poll() is None
    # Until the session is open a signal has its default effect: SIGTERM ends the process, Ctrl-C
    # is KeyboardInterrupt (exit 130).
    assert stopped_within(watch, sig, 2.0) == (130 if sig == signal.SIGINT else -signal.SIGTERM)


def test_a_service_by_hand_says_it_waits_for_its_router_and_ends_on_sigterm(data_dir):
    endpoint = closed_endpoint()
    service = started("service", "fusion", "--connect", endpoint, data_dir=data_dir)
    line = wait_for_line(service, "waiting for it", 60.0)
    assert f"no zenoh router answers at {endpoint} after 3 s" in line and "--connect" in line, line
    stopped_within(service, signal.SIGTERM, 2.0)
