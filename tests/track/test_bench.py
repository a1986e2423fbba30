"""The track benchmark runs and reports the numbers it promises."""

from __future__ import annotations

from payload_app.track.bench import geolocation_rate, tracker_update_ms


def test_tracker_update_bench_confirms_every_target() -> None:
    result = tracker_update_ms(10, frames=5)
    assert result["confirmed_tracks"] == 10
    assert 0.0 < result["median_ms"] <= result["max_ms"]


def test_geolocation_rate_locates_every_detection() -> None:
    result = geolocation_rate(5, repeats=2)
    assert result["located"] == 5 and result["batched_per_s"] > 0 and result["single_calls_per_s"] > 0
