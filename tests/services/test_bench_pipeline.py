"""bench pipeline's figures from pose records and metrics counters (hand-made cases)."""

from __future__ import annotations

import numpy as np
import pytest

from depthpose.services.commands.bench_pipeline import latency_summary, stage_drops


def test_latency_figures_of_a_phase():
    # (seq, t_capture_ns, fusion latency ms, received ns, local-only, person) of 6 poses over 2 s:
    # two people in each of 3 frames.
    latency = np.array([10.0, 10.0, 12.0, 12.0, 30.0, 30.0])
    seq, person = [0, 0, 1, 1, 2, 2], [1, 2, 1, 2, 1, 2]
    rows = np.stack([seq, np.zeros(6), latency, (latency + 1.0) * 1e6, [0, 0, 0, 1, 0, 0], person], axis=1)
    s = latency_summary(rows, 2.0)
    assert s["poses"] == 6 and s["delivered_fps"] == 3.0 and s["local_only"] == 1
    assert s["frames_fps"] == 1.5 and s["people_per_frame"] == 2.0
    assert s["latency_p50_ms"] == 12.0 and s["latency_max_ms"] == 30.0
    assert s["client_latency_p50_ms"] == pytest.approx(13.0)  # one millisecond more
    assert (s["latency_p50_first_third_ms"], s["latency_p50_last_third_ms"]) == (10.0, 30.0)  # a growing backlog
    assert latency_summary(np.zeros((0, 6)), 2.0) == {"poses": 0, "delivered_fps": 0.0, "frames_fps": 0.0}


def test_drops_are_counter_differences_per_stage():
    before = {"features": {"frame_dropped": 3}, "fusion": {"features_dropped": 1, "local_only": 2}}
    after = {
        "features": {"frame_dropped": 10},
        "fusion": {"features_dropped": 1, "local_only": 5},
        "lookup": {"features_dropped": 4},
    }
    drops = stage_drops(before, after)
    assert drops["features_frames_dropped"] == 7 and drops["fusion_local_only"] == 3
    assert drops["lookup_features_dropped"] == 4 and drops["fusion_features_dropped"] == 0
    assert drops["capture_late"] == 0
