"""``depthpose bench faults``: the hostile messages it makes, and a short run against a real system."""

from __future__ import annotations

import json
import subprocess

from depthpose.bench.faults import MUTATIONS, hostile_payloads
from depthpose.camera import SR4000
from depthpose.messages import FrameMessage, MessageError, decode, encode
from depthpose.services.supervisor import depthpose_argv


def _frame() -> bytes:
    import numpy as np

    return encode(
        FrameMessage(
            camera="a",
            stream=1,
            seq=0,
            t_capture_ns=1,
            intrinsics=SR4000,
            depth=np.zeros(SR4000.shape, np.uint16),
            background_id=0,
        )
    )


def test_hostile_payloads_are_reproducible_and_mostly_rejected():
    valid = _frame()
    first = list(hostile_payloads(valid, 200, seed=3))
    assert first == list(hostile_payloads(valid, 200, seed=3))  # a rerun sends the same messages
    assert {m for m, _ in first} == set(MUTATIONS) and all(p != valid for _, p in first)
    rejected = 0
    for _, payload in first:
        try:
            decode(payload, FrameMessage)
        except MessageError:
            rejected += 1
    # Bit flips inside the depth pixels leave a valid frame; nearly everything else is refused.
    assert rejected >= 0.7 * len(first)


def test_a_short_run_measures_every_part_and_nothing_dies(tmp_path, data_dir, small_db):
    out = tmp_path / "faults"
    argv = depthpose_argv(
        "bench",
        "faults",
        "--messages",
        "200",
        "--kill",
        "features",
        "--cameras",
        "200",
        "--warmup",
        "1",
        "--measure",
        "2",
        "--clip-seconds",
        "2",
        "--db",
        str(small_db),
        "--out",
        str(out),
        data_dir=data_dir,
    )
    done = subprocess.run(argv, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=540)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    document = json.loads((out / "results.json").read_text())
    assert document["benchmark"] == "faults" and "--messages 200" in document["command"]
    results = document["results"]
    hostile = results["hostile"]
    assert len(hostile["keys"]) >= 9 and hostile["messages"] == 200 * len(hostile["keys"])
    assert hostile["processes_before"] == hostile["processes_after"] == 6  # no process died ...
    assert hostile["same_pids"] and hostile["restarts"] == 0  # ... nor was restarted
    assert sum(hostile["rejected"].values()) > 0 and hostile["rejected_by_reason"]  # rejections counted
    assert hostile["pose_fps_before"] > 0 and hostile["pose_fps_after"] > 0
    assert set(hostile["memory"]) == {"router", "capture", "features", "lookup", "fusion", "gateway"}
    (kill,) = results["kills"]
    assert kill["service"] == "features" and 0 < kill["restarted_s"] <= kill["back_s"]
    assert 0 < results["router"]["back_s"]
    stall = results["stall"]
    assert 0 < stall["health_503_s"] < stall["restarted_s"] <= stall["back_s"]
    assert results["cameras"]["cameras"] == 200 and results["cameras"]["real_camera_served"]
    assert set(results["targets_met"]) == {"hostile", "kill", "router", "stall", "cameras"}
    report = (out / "results.md").read_text()
    assert "## Hostile messages" in report and "SIGKILL features" in report and "200 camera ids" in report
    assert "target met" in done.stdout and "SIGKILL features" in done.stdout
