"""Smoke tests of ``depthpose bench accuracy``, ``bench speed`` and ``bench smoothing`` on a tiny
suite, a few frames."""

import json

import numpy as np
import pytest

from depthpose.bench import speed, suite
from depthpose.bench.speed import scipy_geodesic_extrema
from depthpose.bench.suite import Actor, Loss, PersonSpec, SequenceSpec
from depthpose.body import load_body_model
from depthpose.cli import main
from depthpose.commands import bench_speed
from depthpose.sim.simulate import Placement
from depthpose.skeleton import JOINT_NAMES
from depthpose.tracker.database_build import build_database_from_clips
from depthpose.tracker.extrema import geodesic_extrema
from depthpose.tracker.graph import pixel_graph

#: Two short sequences on the tracking model's own body: one plain, one on the Kinect with a garbage frame.
TINY_SUITE = (
    SequenceSpec("tiny-punch", "02_05", 1.0, 0.2, ("arms",)),
    SequenceSpec("tiny-garbage", "02_08", 0.0, 0.3, ("recovery",), camera="kinect-half", loss=Loss("garbage", 0.1)),
)
#: One short sequence on another body: the base mesh, 1.9 m tall.
TINY_OTHER_SUITE = (SequenceSpec("tiny-punch-base", "02_05", 1.0, 0.2, ("arms",), actor=Actor("base", 1.9)),)
#: Two people side by side for a few frames.
TINY_PEOPLE_SUITE = (
    SequenceSpec(
        "tiny-pair",
        "02_05",
        1.0,
        0.2,
        ("people",),
        actor=Actor("female1605"),
        placement=Placement(3.5, lateral_m=0.5),
        others=(PersonSpec("02_04", 0.0, Actor("proxy741"), Placement(3.6, lateral_m=-0.6)),),
    ),
)


@pytest.fixture(scope="module")
def tiny_db(data_dir, tmp_path_factory):
    """A small database of one training clip (02_02, outside the evaluation split)."""
    body = load_body_model(data_dir)
    path = tmp_path_factory.mktemp("db") / "tiny.npz"
    build_database_from_clips(["02_02"], body, data_dir=data_dir, threshold=0.05).save(path)
    return path


def test_bench_accuracy_writes_its_tables_and_figures(tiny_db, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(suite, "QUICK_SUITE", TINY_OTHER_SUITE)
    monkeypatch.setattr(suite, "QUICK_OWN_BODY_SUITE", TINY_SUITE)
    monkeypatch.setattr(suite, "QUICK_PEOPLE_SUITE", TINY_PEOPLE_SUITE)
    assert main(["bench", "accuracy", "--quick", "--actors", "all", "--db", str(tiny_db), "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["benchmark"] == "accuracy" and "cpu" in doc["machine"]
    assert doc["command"].startswith("depthpose bench accuracy --quick --actors all --out")
    results = doc["results"]
    assert [s["name"] for s in results["sequences"]] == ["tiny-punch-base", "tiny-punch", "tiny-garbage"]
    assert [s["own_body"] for s in results["sequences"]] == [False, True, True]
    other, punch, garbage = results["sequences"]
    assert other["actor"] == "base 1.90 m" and "own-body" in punch["covers"] and "actor" in other["covers"]
    assert results["modes"] == ["hybrid", "local", "db"] and results["database"]["clips"] == ["02_02"]
    assert (punch["frames"], garbage["frames"], garbage["counted_frames"]) == (6, 9, 8)
    for mode in results["modes"]:
        m = punch["modes"][mode]
        assert len(m["frame_error_mm"]) == 6 and len(m["per_joint_mm"]) == 20
        assert 0 < m["mean_mm"] < 1000 and 0 <= m["within_share"] <= 1 and 0 <= m["worst_frame"] < 6
        assert sum(m["voting"].values()) == pytest.approx(1.0, abs=1e-3)
    assert punch["modes"]["db"]["voting"] == {"database": 1.0}
    assert garbage["loss"]["frame"] == 3 and set(garbage["loss"]["modes"]) == set(results["modes"])
    # overall pools the sequences without a loss, the own body apart: here one punch each
    own = results["overall"]["own"]
    assert own["sequences"] == ["tiny-punch"] and results["overall"]["other"]["sequences"] == ["tiny-punch-base"]
    assert own["modes"]["hybrid"]["mean_mm"] == pytest.approx(punch["modes"]["hybrid"]["mean_mm"], abs=0.01)
    assert results["overall"]["all"]["sequences"] == ["tiny-punch-base", "tiny-punch"]
    assert list(results["by_actor"]) == ["base", "male1591 (own body)"]
    assert own["feature_check"]["frames"] <= 6 and results["hardest_sequence"] == "tiny-punch-base"
    # The two people: apart from the pools, each person matched, together and alone, hybrid only (--quick).
    (pair,) = results["people"]
    assert pair["name"] == "tiny-pair" and pair["frames"] == 6 and not {"tiny-pair"} & set(own["sequences"])
    assert [p["actor"] for p in pair["people"]] == ["female1605", "proxy741"]
    for p in pair["people"]:
        m = p["modes"]["hybrid"]
        assert list(p["modes"]) == ["hybrid"] and len(m["frame_error_mm"]) == 6 and m["ids"]
        assert 0 < m["alone"]["mean_mm"] < 1000 and m["together"]["frames"] == 6 and p["hidden"] is None
    md = (tmp_path / "results.md").read_text()
    assert "## Feature check" in md and "## Recovery" in md and "| tiny-garbage |" in md
    assert "## Overall, other bodies" in md and "## Overall, the tracking model's own body" in md
    assert "## Per actor" in md and "| tiny-punch-base | 02_05 1-1.2 s, sr4000, base 1.90 m |" in md
    assert "## Two people" in md and "| tiny-pair | proxy741 | hybrid |" in md
    for png in ("fig5_sequences.png", "error_over_time.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = capsys.readouterr().out
    assert "mean error (mm)" in out and "quick all-actors suite, other bodies: 1 sequences" in out
    assert "quick all-actors suite, own body:" in out and results["suite"] == "quick all-actors"
    assert "two people" in out and "tiny-pair" in out


def test_bench_accuracy_refuses_a_database_holding_a_suite_clip(data_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(suite, "QUICK_SUITE", TINY_SUITE)
    path = tmp_path / "leaky.npz"
    build_database_from_clips(["02_05"], load_body_model(data_dir), data_dir=data_dir, threshold=0.2).save(path)
    assert main(["bench", "accuracy", "--quick", "--db", str(path), "--out", str(tmp_path)]) == 1
    assert "holds clip(s) 02_05" in capsys.readouterr().err
    assert not (tmp_path / "results.json").exists()


def test_bench_speed_writes_table1_and_fig3(tiny_db, tmp_path, monkeypatch):
    for key, value in speed.ONE_CORE_ENV.items():  # as the child process has them: run in-process
        monkeypatch.setenv(key, value)
    assert main(["bench", "speed", "--frames", "3", "--db", str(tiny_db), "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "speed.json").read_text())
    assert doc["environment"] == speed.ONE_CORE_ENV
    rows = doc["results"]["resolutions"]
    assert [r["working_size"] for r in rows] == ["176x144", "88x72", "320x240"]
    assert [r["paper"]["total"] if r["paper"] else None for r in rows] == [16.6, 10.0, None]
    for r in rows:
        assert r["frames"] == 3 and set(r["stages"]) == {"prep", "local_opt", "extrema", "lookup", "voting", "total"}
        assert 0 < r["stages"]["total"]["median_ms"] <= r["stages"]["total"]["p95_ms"]
        ex = r["extrema"]["variants"]
        # Fig. 3: after pass 0 the incremental variant visits a fraction of the nodes the others do
        assert ex["incremental"]["visits_median"][0] == ex["restarting"]["visits_median"][0]
        assert max(ex["incremental"]["visits_median"][1:]) < 0.5 * min(ex["restarting"]["visits_median"][1:])
        assert ex["scipy"]["visits_median"] == ex["restarting"]["visits_median"]  # every node, every pass
        assert r["extrema"]["agree"]["restarting"] == 1.0
    distances = {r["distance_m"]: r for r in doc["results"]["distances"]}
    assert sorted(distances) == [1.0, 1.5, 2.5, 4.0]
    # A close body gets larger blocks (its points bounded), a far one keeps 2x2; 'fixed' never moves.
    assert distances[1.0]["camera_points"] > 2.5 * distances[2.5]["camera_points"]
    assert min(int(b) for b in distances[1.0]["variants"]["bounded"]["blocks"]) >= 4
    assert distances[4.0]["variants"]["bounded"]["blocks"] == {"2": 3}
    assert all(r["variants"]["fixed"]["blocks"] == {"2": 3} for r in distances.values())
    md = (tmp_path / "speed.md").read_text()
    assert "| 176x144 | 176x144 | ours, median |" in md and "| paper | 16.6 |" in md
    assert "## Bounded cost at any distance" in md and "| 1 m |" in md
    for png in ("table1_stages.png", "fig3_extrema.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_speed_runs_itself_in_a_one_thread_child(monkeypatch, tmp_path):
    for key in speed.ONE_CORE_ENV:
        monkeypatch.delenv(key, raising=False)
    calls = []

    class Done:
        returncode = 0

    def fake_run(argv, env, check):
        calls.append((argv, env))
        return Done()

    monkeypatch.setattr(bench_speed.subprocess, "run", fake_run)
    assert main(["bench", "speed", "--frames", "7", "--out", str(tmp_path)]) == 0
    ((argv, env),) = calls
    assert argv[1:3] == ["-m", "depthpose.cli"] and argv[3:] == [
        "bench",
        "speed",
        "--frames",
        "7",
        "--out",
        str(tmp_path),
    ]
    assert all(env[k] == "1" for k in speed.ONE_CORE_ENV)
    assert main(["bench", "speed", "--frames", "1000", "--out", str(tmp_path)]) == 1


def test_bench_smoothing_writes_jitter_and_lag(tiny_db, tmp_path, capsys):
    argv = ["bench", "smoothing", "--frames", "20", "--warmup", "5", "--db", str(tiny_db), "--out", str(tmp_path)]
    assert main(argv) == 0
    doc = json.loads((tmp_path / "smoothing.json").read_text())
    results = doc["results"]
    assert results["settings"] == {"min_cutoff": 0.3, "beta": 7.0, "d_cutoff": 1.0, "reset_after_s": 0.5}
    still, moving = results["still"], results["moving"]
    assert still["jitter_truth_mm"] == 0.0 and still["jitter_raw_mm"] > still["jitter_smoothed_mm"] > 0
    assert moving["jitter_truth_mm"] > 1.0  # the clip moves
    assert set(moving["lag_ms"]) == set(JOINT_NAMES) and 0 <= moving["lag_speed_weighted_ms"] <= 200
    assert list(results["ramp_lag_ms"]) == ["0.25", "0.5", "1", "2"]
    assert results["ramp_lag_ms"]["1"] < 1e3 / 30  # the filter alone: under a frame at 1 m/s
    assert "| still |" in (tmp_path / "smoothing.md").read_text()
    out = capsys.readouterr().out
    assert "jitter raw mm/frame" in out and "ramp lag:" in out
    with pytest.raises(SystemExit) as refused:  # argparse refuses it, naming it
        main([*argv, "--beta", "-1"])
    assert refused.value.code == 2 and "argument --beta: must be >= 0" in capsys.readouterr().err


def test_lag_and_jitter_measures_on_known_tracks():
    from depthpose.bench.smoothing import jitter_mm, lag_ms

    t = np.arange(90) / 30.0
    track = np.stack([np.sin(2 * t), np.cos(3 * t), 2 + 0 * t], axis=1)
    later = np.stack([np.sin(2 * (t - 0.05)), np.cos(3 * (t - 0.05)), 2 + 0 * t], axis=1)  # 50 ms behind
    assert lag_ms(track, later, 30.0) == pytest.approx(50, abs=1)
    assert lag_ms(track, track, 30.0) == 0
    steps = np.zeros((4, 2, 3))
    steps[:, 0, 0] = [0.0, 0.001, 0.003, 0.006]  # 1, 2, 3 mm; the other joint still
    assert jitter_mm(steps) == pytest.approx(1.0)


def test_scipy_extrema_equal_the_incremental_ones_on_a_hand_made_graph():
    mask = np.zeros((7, 9), bool)
    mask[3, :] = True  # a horizontal bar ...
    mask[:, 4] = True  # ... crossed by a vertical one
    points = np.zeros((7, 9, 3), np.float32)
    points[..., 0] = np.arange(9) / 32
    points[..., 1] = np.arange(7)[:, None] / 32
    graph = pixel_graph(points, mask, max_edge_m=0.05)
    ours = geodesic_extrema(graph, n=6)
    nodes, seconds = scipy_geodesic_extrema(graph, source=ours.source, n=6)
    assert nodes.tolist() == ours.nodes.tolist() and len(seconds) == 6
    assert {tuple(p) for p in graph.node_pixel[nodes[:4]]} == {(3, 0), (3, 8), (0, 4), (6, 4)}  # the 4 tips
