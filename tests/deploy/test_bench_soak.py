"""``depthpose bench soak``'s summaries, on made-up samples (the soak itself runs for minutes)."""

from __future__ import annotations

import pytest

from depthpose.services.commands.bench_soak import Sample, drop_summary, memory_summary, rate_summary


def samples(n: int = 31, period_s: float = 10.0, *, rss, late) -> list[Sample]:
    """``n`` samples ``period_s`` apart; ``rss(t)`` and ``late(t)`` give memory and a drop count."""
    return [
        Sample(
            t_s=k * period_s,
            rss_mb={"features": rss(k * period_s)},
            counters={"capture": {"late": late(k * period_s)}, "features": {"frame_dropped": 7}},
            poses=300 - (k % 2),
            interval_s=period_s if k else 0.0,
            gateway_ok=True,
        )
        for k in range(n)
    ]


def test_the_memory_trend_is_the_growth_per_minute():
    flat = memory_summary(samples(rss=lambda t: 250.0 + (1.0 if int(t) % 20 else 0.0), late=lambda t: 0))
    assert flat["features"]["rss_trend_mb_per_min"] == pytest.approx(0.0, abs=0.05)
    leaking = memory_summary(samples(rss=lambda t: 250.0 + 2.0 * t / 60.0, late=lambda t: 0))["features"]
    assert leaking["rss_trend_mb_per_min"] == pytest.approx(2.0)
    assert (leaking["rss_start_mb"], leaking["rss_end_mb"], leaking["rss_max_mb"]) == pytest.approx((250, 260, 260))


def test_growing_drops_show_in_the_last_third():
    # 31 samples over 300 s: no drops for 200 s, then 6 per sample (36 per minute).
    summary = drop_summary(samples(rss=lambda t: 250.0, late=lambda t: max(0, int(t) - 200) * 6 // 10))
    late = summary["capture_late"]
    assert late["total"] == 60 and late["first_third_per_min"] == 0
    assert late["last_third_per_min"] == pytest.approx(36.0)
    assert summary["features_frames_dropped"]["total"] == 0  # a constant count is no new drop
    assert summary["lookup_features_dropped"]["total"] == 0  # a counter never reported


def test_the_rate_is_poses_per_second_per_interval():
    rate = rate_summary(samples(rss=lambda t: 250.0, late=lambda t: 0)[1:])
    assert rate == pytest.approx({"fps_mean": 29.95, "fps_min": 29.9, "fps_max": 30.0})
