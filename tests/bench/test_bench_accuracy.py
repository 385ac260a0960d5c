"""The accuracy benchmark's bookkeeping on hand-made runs: pooling, recovery, a raising tracker."""

import numpy as np
import pytest

from depthpose.bench.accuracy import TRACKER_ERROR, SequenceRun, markdown, summarise, track_guarded
from depthpose.bench.metrics import VisibilityParams
from depthpose.bench.suite import Actor, Loss, SequenceSpec
from depthpose.camera import SR4000
from depthpose.recording import Recording
from depthpose.skeleton import N_JOINTS
from depthpose.tracker.evaluate import TrackRun, joint_errors
from depthpose.tracker.tracker import STAGES, PoseEstimate


def _estimate(joints: np.ndarray, winner: str) -> PoseEstimate:
    return PoseEstimate(
        joints=joints,
        states=("tracked",) * N_JOINTS,
        winner=winner,
        has_person=True,
        timings_ms=dict.fromkeys(STAGES + ("total",), 1.0),
        extrema5=np.zeros((5, 3)),
        extrema20=np.zeros((20, 3)),
    )


def _run(frame_errors_m: list[float], winners: list[str]) -> TrackRun:
    """A run whose every joint is ``frame_errors_m[t]`` off in frame t (along X)."""
    truth = np.zeros((len(frame_errors_m), N_JOINTS, 3))
    est = truth.copy()
    est[..., 0] = np.asarray(frame_errors_m)[:, None]
    return TrackRun([_estimate(e, w) for e, w in zip(est, winners)], joint_errors(est, truth))


def _sequence(spec, per_mode, counted=None):
    runs = {mode: _run(errors, winners) for mode, (errors, winners) in per_mode.items()}
    n = len(next(iter(per_mode.values()))[0])
    counted = np.ones(n, bool) if counted is None else counted
    return SequenceRun(
        spec=spec,
        counted=counted,
        runs=runs,
        end_effectors=np.ones((n, 5, 3)),
        visible=np.zeros((n, 5), bool),
        visibility=VisibilityParams(),
    )


def test_summarise_pools_frames_and_measures_recovery(database_claiming):
    plain = SequenceSpec("plain", "02_05", 0.0, 0.1, ("arms",))  # 3 frames
    lossy = SequenceSpec("lossy", "02_08", 0.0, 0.2, ("arms", "recovery"), loss=Loss("garbage", 0.1))
    a = _sequence(
        plain,
        {
            "hybrid": ([0.05, 0.05, 0.08], ["local", "database", "local"]),
            "local": ([0.2, 0.2, 0.2], ["database", "local", "local"]),
        },
    )
    garbage_counted = np.array([True, True, True, False, True, True])
    b = _sequence(
        lossy,
        {
            "hybrid": ([0.05, 0.04, 0.06, 0.9, 0.3, 0.08], ["local"] * 6),
            "local": ([0.1, 0.1, 0.1, 0.5, 0.5, 0.5], ["local"] * 6),
        },
        garbage_counted,
    )
    results = summarise([a, b], suite_name="test", database=database_claiming(("02_02",)))
    assert results["modes"] == ["hybrid", "local"] and results["frames"] == 9
    seq_a, seq_b = results["sequences"]
    assert seq_a["modes"]["hybrid"]["mean_mm"] == pytest.approx(60.0)
    assert seq_a["modes"]["hybrid"]["voting"] == {
        "local": pytest.approx(2 / 3, abs=1e-4),
        "database": pytest.approx(1 / 3, abs=1e-4),
    }
    assert seq_b["counted_frames"] == 5 and seq_b["modes"]["hybrid"]["worst_frame"] == 4  # not the garbage frame
    # overall: only the sequence without a loss, on the model's own body here; by_cover "arms": both,
    # without the garbage frame
    assert results["overall"]["other"] is None and results["overall"]["all"] is None
    overall = results["overall"]["own"]
    assert overall["sequences"] == ["plain"] and overall["frames"] == 3
    assert overall["worst"]["hybrid"] == {"sequence": "plain", "frame": 2, "mm": pytest.approx(80.0)}
    arms = results["by_cover"]["own"]["arms"]["modes"]["hybrid"]
    assert arms["mean_mm"] == pytest.approx((50 + 50 + 80 + 50 + 40 + 60 + 300 + 80) / 8)
    assert results["by_cover"]["own"]["recovery"]["sequences"] == ["lossy"]
    assert results["by_cover"]["own"]["own-body"]["sequences"] == ["plain", "lossy"]
    assert results["hardest_sequence"] == "plain"
    # recovery: from frame 4 (after the garbage frame 3)
    rec = seq_b["loss"]["modes"]
    assert rec["hybrid"]["pre_loss_median_mm"] == pytest.approx(50.0)
    assert rec["hybrid"]["frames_to_within"] == 1  # frame 5: 8 cm
    assert rec["hybrid"]["frames_to_pre_loss"] is None  # never back to 5 cm
    assert rec["local"]["frames_to_within"] is None  # 10 cm is not under 10 cm
    assert overall["feature_check"]["frames"] == 0  # nothing visible: nothing counted
    md = markdown(results, header="HEADER")
    assert "HEADER" in md and "| plain | 02_05 0-0.1 s, sr4000, male1591 (own body) | 3 | 60 | 200 |" in md
    assert "| lossy | garbage at frame 3 | hybrid | 50 | 1 | - | local |" in md
    assert "## Overall, the tracking model's own body" in md and "## Overall, other bodies" not in md


def test_summarise_reports_the_own_body_apart_from_other_bodies(database_claiming):
    """Headline figures over the other bodies, the own body's apart, both pooled, and per actor."""
    own = _sequence(SequenceSpec("own", "02_05", 0.0, 0.1, ("arms",)), {"hybrid": ([0.02, 0.02, 0.02], ["local"] * 3)})
    base = _sequence(
        SequenceSpec("base", "02_05", 0.0, 0.1, ("arms",), actor=Actor("base", 1.62)),
        {"hybrid": ([0.08, 0.08, 0.08], ["local"] * 3)},
    )
    female = _sequence(
        SequenceSpec("female", "02_04", 0.0, 0.1, ("fast",), actor=Actor("female1605", 1.9)),
        {"hybrid": ([0.05, 0.05, 0.05], ["database"] * 3)},
    )
    results = summarise([base, own, female], suite_name="test", database=database_claiming(("02_02",)))
    overall = results["overall"]
    assert overall["other"]["sequences"] == ["base", "female"] and overall["own"]["sequences"] == ["own"]
    assert overall["other"]["modes"]["hybrid"]["mean_mm"] == pytest.approx(65.0)
    assert overall["own"]["modes"]["hybrid"]["mean_mm"] == pytest.approx(20.0)
    assert overall["all"]["modes"]["hybrid"]["mean_mm"] == pytest.approx(50.0)
    assert {k: v["modes"]["hybrid"]["mean_mm"] for k, v in results["by_actor"].items()} == {
        "base": pytest.approx(80.0),
        "male1591 (own body)": pytest.approx(20.0),
        "female1605": pytest.approx(50.0),
    }
    assert set(results["by_cover"]["other"]) == {"arms", "fast", "actor"}
    assert results["by_cover"]["own"]["arms"]["sequences"] == ["own"]
    assert results["hardest_sequence"] == "base"  # of the other bodies
    assert [(s["own_body"], s["actor"]) for s in results["sequences"]] == [
        (False, "base 1.62 m"),
        (True, "male1591 (own body)"),
        (False, "female1605 1.90 m"),
    ]
    md = markdown(results)
    heads = [line for line in md.splitlines() if line.startswith("## Overall")]
    assert heads == [
        "## Overall, other bodies than the tracking model's (2 sequences without an injected loss, 6 frames)",
        "## Overall, the tracking model's own body (male1591: the inverse crime) "
        "(1 sequences without an injected loss, 3 frames)",
        "## Overall, every sequence (3 sequences without an injected loss, 9 frames)",
    ]
    assert "| joint | hybrid (other) | hybrid (own) |" in md and "| base | 1 | 3 | 80 | 100% |" in md
    assert "| other | actor | 2 | 6 | 65 |" in md and "| own | own-body | 1 | 3 | 20 |" in md
    assert "| **overall, own body** | 0 |" in md


class _Flaky:
    """A tracker stand-in that raises on one frame."""

    def __init__(self, bad: int):
        self.bad, self.resets, self.calls = bad, 0, 0

    def reset(self):
        self.resets += 1

    def track(self, depth, intrinsics, background):
        self.calls += 1
        if self.calls - 1 == self.bad:
            raise ValueError("`extrema` must be finite (5, 3), got (4, 3)")
        return _estimate(np.full((N_JOINTS, 3), 0.01), "local")


def test_track_guarded_records_a_raising_frame_and_goes_on():
    recording = Recording(
        depth=np.zeros((4,) + SR4000.shape, np.uint16),
        timestamps=np.arange(4) / 30,
        intrinsics=SR4000,
        joints=np.zeros((4, N_JOINTS, 3), np.float32),
    )
    tracker = _Flaky(bad=2)
    done = []
    run = track_guarded(tracker, recording, progress=done.append)
    assert [e.winner for e in run.estimates] == ["local", "local", TRACKER_ERROR, "local"]
    assert "ValueError" in run.estimates[2].note and not run.estimates[2].has_person
    assert np.isnan(run.errors[2]).all() and run.errors[3] == pytest.approx(np.full(N_JOINTS, np.sqrt(3) * 0.01))
    assert tracker.resets == 2 and done == [1, 2, 3, 4]  # reset at the start and after the error
