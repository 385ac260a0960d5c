"""``depthpose up``: the whole system as processes, a service killed and restarted, a clean stop."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from pathlib import Path

from service_harness import START_TIMEOUT_S, PoseCollector, free_port, wait_until

from depthpose import bus
from depthpose.bus import SUPERVISOR_ENV
from depthpose.services.supervisor import depthpose_argv

#: Poses must be back this soon after the features service was killed (seconds): the
#: back-off's first delay (0.5 s) plus a start of the service on a busy 2-core machine.
RESTART_TIMEOUT_S = 20.0


def _accepts(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ", 1)[1][0] != "Z"
    except FileNotFoundError:
        return False


def test_up_restarts_a_killed_features_service_and_stops_cleanly(tmp_path, data_dir, small_db, clips):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    argv = depthpose_argv(
        "up",
        "--recording",
        str(clips[0]),
        "--fps",
        "15",
        "--db",
        str(small_db),
        "--endpoint",
        endpoint,
        "--camera-id",
        "up",
        "--log-dir",
        str(tmp_path / "logs"),
        "--http-port",
        str(free_port()),
        data_dir=data_dir,
    )
    with open(tmp_path / "up.out", "wb") as out:
        up = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)
    try:
        wait_until(lambda: _accepts(port), START_TIMEOUT_S, "the router of depthpose up")
        with bus.open_session(bus.BusSettings(connect=(endpoint,))) as session, PoseCollector(session, "up") as poses:
            poses.wait_for(lambda ps: ps, START_TIMEOUT_S, "the first pose")

            def pids():
                return {
                    service: bus.parse_instance(instance)[1]
                    for service, instance in bus.alive_instances(session, camera="up")
                }

            def pipeline():
                found = pids()
                return found if {"capture", "features", "lookup", "fusion"} <= set(found) else None

            before = wait_until(pipeline, 10.0, "the four pipeline services")
            wait_until(  # started once features has had its first output
                lambda: "started a standby of features" in (tmp_path / "up.out").read_text(),
                START_TIMEOUT_S,
                "the standby of features",
            )
            os.kill(before["features"], signal.SIGKILL)
            killed_at = time.monotonic()
            wait_until(
                lambda: pids().get("features") not in (None, before["features"]),
                RESTART_TIMEOUT_S,
                "a new features instance",
            )
            n = len(poses.poses)
            poses.wait_for(lambda ps: len(ps) > n + 5, RESTART_TIMEOUT_S, "poses after the restart")
            back_after = time.monotonic() - killed_at
            routers = [bus.parse_instance(i)[1] for _, i in bus.alive_instances(session, "router")]
            children = [*pids().values(), *routers]
            assert len(children) >= 5
        up.send_signal(signal.SIGTERM)
        assert up.wait(timeout=30) == 0
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    output = (tmp_path / "up.out").read_text()
    assert "depthpose/up/pose" in output and endpoint in output  # where to look
    assert "features" in output and "exited with signal 9" in output  # logged ...
    assert "restarts: features 1" in output  # ... and counted
    assert "promoted the standby of features" in output  # the waiting second process took over
    assert back_after < RESTART_TIMEOUT_S
    assert not [pid for pid in children if _running(pid)]  # every service stopped
    assert not _children_of(up.pid)  # the standbys too


def _children_of(supervisor_pid: int) -> list[int]:
    """The processes still running that the supervisor ``supervisor_pid`` started (by their environment)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            environ = (entry / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"{SUPERVISOR_ENV}={supervisor_pid}".encode() in environ and _running(int(entry.name)):
            found.append(int(entry.name))
    return found


def test_a_taken_router_or_gateway_port_is_one_clear_line_before_anything_starts(capsys):
    from depthpose.cli import main

    for flag in ("--endpoint", "--http-port"):
        router, gateway = free_port(), free_port()
        with socket.socket() as taken:  # another program (another `depthpose up`) listens there
            taken.bind(("127.0.0.1", router if flag == "--endpoint" else gateway))
            taken.listen()
            started = time.monotonic()
            code = main(["up", "--endpoint", f"tcp/127.0.0.1:{router}", "--http-port", str(gateway)])
        err = capsys.readouterr().err
        assert code != 0 and time.monotonic() - started < 5.0
        assert "is taken" in err and "another `depthpose up`" in err and flag in err, err
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_a_clip_or_recording_capture_could_not_load_is_one_clear_line(tmp_path, capsys):
    from depthpose.cli import main

    text = tmp_path / "text.npz"
    text.write_text("not a recording")
    ports = ["--endpoint", f"tcp/127.0.0.1:{free_port()}", "--http-port", str(free_port())]
    for argv, words in (
        (["--motion", "99_99"], "cannot simulate '99_99'"),
        (["--source", "sim:99_99"], "cannot simulate '99_99'"),
        (["--recording", str(text)], "not a recording"),
        (["--source", str(text)], "not a recording"),
    ):
        assert main(["up", *argv, *ports]) != 0
        err = capsys.readouterr().err
        assert words in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_a_second_up_on_a_running_system_is_one_clear_line_within_5_s(tmp_path, data_dir, small_db, clips):
    """A real first ``up``; a second one on its endpoint (the same camera id, or another) names the
    running system and the flag to change, and exits before starting anything."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    first = depthpose_argv(
        "up",
        "--recording",
        str(clips[0]),
        "--db",
        str(small_db),
        "--endpoint",
        endpoint,
        "--camera-id",
        "first",
        "--log-dir",
        str(tmp_path / "logs"),
        "--http-port",
        str(free_port()),
        data_dir=data_dir,
    )
    up = subprocess.Popen(first, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_until(lambda: _accepts(port), START_TIMEOUT_S, "the router of the first depthpose up")
        with bus.open_session(bus.BusSettings(connect=(endpoint,))) as session:
            wait_until(
                lambda: {s for s, _ in bus.alive_instances(session, camera="first")} >= {"features", "fusion"},
                START_TIMEOUT_S,
                "the first up's services",
            )
        for camera, words in (
            ("first", ["camera first runs already at", "features", "--endpoint", "--camera-id"]),
            ("second", ["a zenoh router answers at", "--endpoint"]),
        ):
            second = depthpose_argv(
                "up", "--endpoint", endpoint, "--camera-id", camera, "--http-port", str(free_port()), data_dir=data_dir
            )
            started = time.monotonic()
            done = subprocess.run(second, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=30)
            assert done.returncode != 0 and time.monotonic() - started < 5.0
            err = done.stderr.strip()
            assert all(w in err for w in words) and endpoint in err, err
            assert "Traceback" not in err and len(err.splitlines()) == 1 and "depthpose up:" not in done.stdout, err
        assert up.poll() is None  # the first system runs on
    finally:
        up.send_signal(signal.SIGTERM)
        try:
            up.wait(timeout=30)
        except subprocess.TimeoutExpired:
            up.kill()
            up.wait()


def test_up_runs_several_cameras_each_with_its_own_pipeline(tmp_path, data_dir, small_db, clips):
    """``--camera-id`` repeated, ``--source`` once per camera: one router and gateway, a pipeline per
    camera; each camera's poses are its own recording's."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    argv = depthpose_argv(
        "up",
        "--camera-id",
        "left",
        "--camera-id",
        "right",
        "--source",
        str(clips[0]),
        "--source",
        str(clips[1]),
        "--max-people",
        "1",
        "--fps",
        "15",
        "--no-standby",
        "--db",
        str(small_db),
        "--endpoint",
        endpoint,
        "--log-dir",
        str(tmp_path / "logs"),
        "--http-port",
        str(free_port()),
        data_dir=data_dir,
    )
    with open(tmp_path / "up.out", "wb") as out:
        up = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)
    try:
        wait_until(lambda: _accepts(port), START_TIMEOUT_S, "the router of depthpose up")
        with (
            bus.open_session(bus.BusSettings(connect=(endpoint,))) as session,
            PoseCollector(session, "left") as left,
            PoseCollector(session, "right") as right,
        ):
            for poses, name in ((left, "left"), (right, "right")):
                poses.wait_for(lambda ps: len(ps) >= 5, START_TIMEOUT_S, f"poses of {name}")
            for name in ("left", "right"):
                found = {service for service, _ in bus.alive_instances(session, camera=name)}
                assert {"capture", "features", "lookup", "fusion"} <= found, (name, found)
            assert (
                len(bus.alive_instances(session, "router")) == 1 and len(bus.alive_instances(session, "gateway")) == 1
            )
            streams = {name: {p.stream for p in poses.poses} for name, poses in (("left", left), ("right", right))}
            assert streams["left"].isdisjoint(streams["right"])  # two captures
        up.send_signal(signal.SIGTERM)
        assert up.wait(timeout=30) == 0
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    output = (tmp_path / "up.out").read_text()
    assert (
        f"camera left, source recording:{clips[0]}" in output and f"camera right, source recording:{clips[1]}" in output
    )
    assert "depthpose/*/pose" in output


def test_bad_several_camera_flags_are_one_clear_line(capsys):
    from depthpose.cli import main

    assert main(["up", "--camera-id", "a", "--camera-id", "a"]) == 1
    assert "--camera-id names a camera twice: a, a" in capsys.readouterr().err
    assert (
        main(
            [
                "up",
                "--camera-id",
                "a",
                "--camera-id",
                "b",
                "--source",
                "x.npz",
                "--source",
                "y.npz",
                "--source",
                "z.npz",
            ]
        )
        == 1
    )
    assert "3 --source for 2 cameras" in capsys.readouterr().err
    assert main(["up", "--max-people", "7"]) == 1
    assert "--max-people must be 1-6, got 7" in capsys.readouterr().err
