"""Transport set-up without a network: zenoh configs, key expressions, inboxes, configuration."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading

import pytest
import zenoh

from depthpose import bus
from depthpose.config import ConfigError, resolve_options, suppress_defaults


def _config_json(settings: bus.BusSettings) -> dict:
    return json.loads(str(bus.zenoh_config(settings)))


def test_the_default_config_is_a_loopback_client_with_scouting_and_gossip_off():
    c = _config_json(bus.BusSettings())
    assert c["mode"] == "client" and c["connect"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert c["scouting"]["multicast"]["enabled"] is False and c["scouting"]["gossip"]["enabled"] is False
    assert c["connect"]["timeout_ms"] == -1  # wait for the router instead of failing
    r = _config_json(bus.BusSettings.router())
    assert r["mode"] == "router" and r["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert r["connect"]["endpoints"] == [] and r["scouting"]["multicast"]["enabled"] is False


def test_settings_win_over_a_zenoh_config_file(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text(
        '{ mode: "peer", scouting: { multicast: { enabled: true } }, transport: { link: { tx: { lease: 7000 } } } }'
    )
    c = _config_json(bus.BusSettings(connect=("tcp/10.0.0.1:7447",), zenoh_config=path))
    assert c["mode"] == "client" and c["scouting"]["multicast"]["enabled"] is False
    assert c["connect"]["endpoints"] == ["tcp/10.0.0.1:7447"]
    assert c["transport"]["link"]["tx"]["lease"] == 7000  # the rest comes from the file
    with pytest.raises(ValueError, match="zenoh config"):
        bus.zenoh_config(bus.BusSettings(zenoh_config=tmp_path / "missing.json5"))


def test_bad_settings_name_the_field():
    with pytest.raises(ValueError, match="`mode`"):
        bus.BusSettings(mode="satellite")
    with pytest.raises(ValueError, match="`connect`"):
        bus.BusSettings(connect=("127.0.0.1:7447",))
    with pytest.raises(ValueError, match="client needs"):
        bus.BusSettings(connect=())
    with pytest.raises(ValueError, match="`camera`"):
        bus.NodeSettings(camera="cam/0")


def test_key_expressions_are_per_camera_and_valid():
    keys = [
        bus.frame_key("cam0"),
        bus.background_key("cam0"),
        bus.features_key("cam0"),
        bus.hypothesis_key("cam0"),
        bus.pose_key("cam0"),
        bus.metrics_key("cam0", "fusion", "cam0.h.12"),
        bus.alive_key("lookup", "cam0.h.12"),
    ]
    assert keys == [
        "depthpose/cam0/frame",
        "depthpose/cam0/background",
        "depthpose/cam0/features",
        "depthpose/cam0/hypothesis",
        "depthpose/cam0/pose",
        "depthpose/cam0/metrics/fusion/cam0.h.12",
        "depthpose/@alive/lookup/cam0.h.12",
    ]
    for key in keys + [bus.pose_key(), bus.metrics_key(), bus.alive_key("lookup", bus.camera_instances("cam0"))]:
        zenoh.KeyExpr(key)  # raises on an invalid key expression
    camera_keys = zenoh.KeyExpr(bus.alive_key("lookup", bus.camera_instances("cam0")))
    assert camera_keys.intersects(zenoh.KeyExpr("depthpose/@alive/lookup/cam0.h.12"))
    assert not camera_keys.intersects(zenoh.KeyExpr("depthpose/@alive/lookup/cam01.h.12"))
    instance = bus.instance_id("cam-1", pid=4321)
    assert bus.parse_instance(instance) == ("cam-1", 4321)
    for bad in ("", "a b", "a/b", "a*", "x" * 65, "cam.0"):
        with pytest.raises(ValueError, match="`camera`"):
            bus.pose_key(bad)


def test_an_inbox_keeps_the_newest_and_counts_what_it_drops():
    counters = bus.Counters()
    latest = bus.Inbox("frame", counters)
    for k in range(5):
        latest.put(bytes([k]))
    assert latest.take(0.0) == b"\x04" and latest.take(0.0) is None
    counts, _ = counters.snapshot()
    assert counts == {"frame_received": 5, "frame_dropped": 4}
    backlog = bus.Inbox("hypothesis", counters, capacity=3)
    for k in range(5):
        backlog.put(bytes([k]))
    assert backlog.take_all() == [b"\x02", b"\x03", b"\x04"]
    assert counters.snapshot()[0]["hypothesis_dropped"] == 2
    got = []
    waiter = threading.Thread(target=lambda: got.append(latest.take(10.0)))
    waiter.start()
    latest.put(b"late")  # wakes the waiting taker
    waiter.join(10.0)
    assert got == [b"late"]


def test_the_newest_in_the_stream_wins_not_the_last_to_arrive():
    """ServiceNode.take_newest's rule (bus._StreamOrder): copies of a past frame are stale, a seq
    that jumps further ahead than the stream can move is refused until 5 in a row agree, a new
    stream is taken when its own has nothing new."""
    from types import SimpleNamespace as M

    order = bus._StreamOrder()
    pick, stale, jumped = order.choose([M(stream=1, seq=10)], now=0.0)
    assert (pick.seq, stale, jumped) == (10, 0, 0)
    # a flood of copies of frame 10 around the real frame 11: frame 11 wins, the copies are stale
    batch = [M(stream=1, seq=10), M(stream=1, seq=11), M(stream=1, seq=10), M(stream=1, seq=10)]
    pick, stale, jumped = order.choose(batch, now=0.033)
    assert (pick.seq, stale, jumped) == (11, 3, 0)
    # a flipped bit makes a seq of 2**40: refused, and the real frame 12 still follows
    pick, stale, jumped = order.choose([M(stream=1, seq=2**40), M(stream=1, seq=12)], now=0.066)
    assert (pick.seq, stale, jumped) == (12, 0, 1)
    assert order.choose([M(stream=1, seq=2**40)], now=0.07) == (None, 0, 1)
    # after a long gap the stream may be far ahead: accepted when the time allows it ...
    pick, _, jumped = order.choose([M(stream=1, seq=12 + 3000)], now=10.0)
    assert pick.seq == 3012 and jumped == 0
    # ... or when five frames in a row, each near the one before, say the stream is there
    for k in range(4):
        assert order.choose([M(stream=1, seq=900_000 + k)], now=10.01 + k * 0.001)[0] is None
    assert order.choose([M(stream=1, seq=900_004)], now=10.02)[0].seq == 900_004
    # capture started again: another stream, taken when the current one has nothing new
    pick, stale, _ = order.choose([M(stream=2, seq=0), M(stream=1, seq=5)], now=10.05)  # 5: a stale copy
    assert (pick.stream, pick.seq, stale) == (2, 0, 1)
    assert order.choose([M(stream=2, seq=1)], now=10.08)[0].seq == 1


def test_an_inbox_counts_the_drops_of_the_warm_up_apart():
    counters = bus.Counters()
    warming_up = [True]
    box = bus.Inbox("frame", counters, warming_up=lambda: warming_up[0])
    for k in range(4):  # the first output has not gone: kernels compiling
        box.put(bytes([k]))
    warming_up[0] = False
    for k in range(3):
        box.put(bytes([k]))
    counts, _ = counters.snapshot()
    assert counts == {"frame_received": 7, "frame_dropped_warmup": 3, "frame_dropped": 3}


def _options(parser: argparse.ArgumentParser) -> None:
    bus.add_node_options(parser)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--loop", action=argparse.BooleanOptionalAction, default=True)


def _explicit(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    _options(parser)
    suppress_defaults(parser)
    return parser.parse_args(list(argv))


def test_options_come_from_defaults_file_environment_and_flags_in_that_order(tmp_path):
    path = tmp_path / "depthpose.toml"
    path.write_text(
        'camera-id = "file-cam"\nmetrics_period = 5\n[zenoh]\nconnect = ["tcp/10.0.0.1:7447"]\n'
        "[capture]\nfps = 12.5\nloop = false\n[fusion]\nfps = 99\n"
    )
    ns = resolve_options(_options, _explicit(), section="capture", config_file=path, environ={})
    assert (ns.camera_id, ns.connect, ns.fps, ns.loop, ns.metrics_period) == (
        "file-cam",
        ["tcp/10.0.0.1:7447"],
        12.5,
        False,
        5.0,
    )
    env = {
        "DEPTHPOSE_CAMERA_ID": "env-cam",
        "DEPTHPOSE_ZENOH_CONNECT": "tcp/10.0.0.2:7447, tcp/10.0.0.3:7447",
        "DEPTHPOSE_CONFIG": str(path),
    }
    ns = resolve_options(_options, _explicit(), section="capture", environ=env)
    assert ns.camera_id == "env-cam" and ns.connect == ["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"]
    ns = resolve_options(_options, _explicit("--camera-id", "flag-cam", "--loop"), section="capture", environ=env)
    assert ns.camera_id == "flag-cam" and ns.loop is True and ns.fps == 12.5
    ns = resolve_options(_options, _explicit(), section="capture", environ={})
    assert (ns.camera_id, ns.fps, ns.mode) == ("cam0", 30.0, "client")  # the defaults


def test_configuration_mistakes_are_errors_that_say_where(tmp_path):
    path = tmp_path / "depthpose.toml"
    for text, words in [
        ("[capture]\nfsp = 3\n", "unknown option 'fsp'"),
        ('[capture]\nfps = "fast"\n', "invalid float"),
        ("[captur]\nfps = 3\n", r"unknown table \[captur\]"),
        ('[capture]\nfps = 3\n[zenoh]\nmode = "satellite"\n', "invalid choice"),
        ("fps = [\n", "not valid TOML"),
        ("[capture]\nfps = [1, 2]\n", "can't be set to a list"),
        ("camera-id = true\n", "'camera-id' is not a switch"),
        ("[capture]\nfps = {a = 1}\n", "must be a string, number, boolean or list"),
        ('[capture]\nloop = "yes"\n', "'loop' is a switch: true or false"),
    ]:
        path.write_text(text)
        with pytest.raises(ConfigError, match=words):
            resolve_options(
                _options, _explicit(), section="capture", config_file=path, environ={}, sections=("capture", "fusion")
            )
    with pytest.raises(ConfigError, match="cannot read"):
        resolve_options(_options, _explicit(), section="capture", config_file=tmp_path / "none.toml", environ={})
    # A bad value in the file is refused even where the environment sets the option too.
    path.write_text('[zenoh]\nmode = "satellite"\n')
    with pytest.raises(ConfigError, match="invalid choice: 'satellite'"):
        resolve_options(
            _options, _explicit(), section="capture", config_file=path, environ={"DEPTHPOSE_ZENOH_MODE": "peer"}
        )


def test_a_flood_of_warnings_is_logged_a_few_lines_per_period_and_the_rest_counted(caplog, monkeypatch):
    import logging

    now = [100.0]
    monkeypatch.setattr(bus.time, "monotonic", lambda: now[0])
    limited = bus.RateLimitedLog(logging.getLogger("test.flood"), burst=3, period_s=10.0)
    with caplog.at_level(logging.WARNING, "test.flood"):
        for k in range(50):
            limited.warning("rejected %d", k)
        assert [r.getMessage() for r in caplog.records] == ["rejected 0", "rejected 1", "rejected 2"]
        now[0] += 10.0  # the next period: first what was left out, then lines again
        limited.warning("rejected %d", 50)
    assert [r.getMessage() for r in caplog.records][3:] == [
        "... and 47 more like it in 10 s, not logged (counted in the metrics)",
        "rejected 50",
    ]


@pytest.mark.parametrize("name", ["watchdog_s", "restart_after_s", "metrics_period_s"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
def test_node_settings_refuse_a_bad_time(name, value):
    with pytest.raises(ValueError, match=f"`{name}` must be a finite number > 0"):
        bus.NodeSettings(**{name: value})


@pytest.mark.parametrize("value", [0.0, -3.0, float("nan"), float("inf")])
def test_bus_settings_refuse_a_bad_connect_timeout(value):
    with pytest.raises(ValueError, match="`connect_timeout_s` must be a finite number > 0 or None"):
        bus.BusSettings(connect_timeout_s=value)


@pytest.mark.parametrize(
    ("flag", "value", "message"),
    [
        ("--watchdog", "-1", "`watchdog_s` must be a finite number > 0"),
        ("--restart-after", "nan", "`restart_after_s` must be a finite number > 0"),
        ("--connect-timeout", "0", "argument --connect-timeout: must be a finite number > 0"),
    ],
)
def test_a_service_with_a_bad_time_flag_says_so_in_one_line(flag, value, message):
    run = subprocess.run(
        [sys.executable, "-m", "depthpose.cli", "service", "features", flag, value, "--connect", "tcp/127.0.0.1:1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode != 0 and message in run.stderr and "Traceback" not in run.stderr, run.stderr
