"""DO_SET_CAM_TRIGG_DIST at the trigger: a time-mode trigger switched to distance flown and back."""

from __future__ import annotations

import itertools

import pymap3d
import pytest

from payload_app.sensors.settings import TriggerSettings
from payload_app.sensors.trigger import TriggerScheduler

LAT0, LON0, ALT0 = 47.397742, 8.545594, 588.0


def _position(north_m: float, east_m: float) -> tuple[float, float, float]:
    lat, lon, alt = pymap3d.ned2geodetic(north_m, east_m, 0.0, LAT0, LON0, ALT0)
    return float(lat), float(lon), float(alt)


def test_set_distance_triggers_by_distance_flown_then_back_to_time() -> None:
    now = [0]
    trig = TriggerScheduler(TriggerSettings(mode="time", rate_hz=2.0, min_interval_ms=20.0), now_ns=lambda: now[0])
    trig.set_distance(15.0, trigger_now=True)
    assert trig.mode == "distance" and trig.distance_m == 15.0
    fired: list[tuple[float, str]] = []
    for step in range(1000):  # 10 m/s along a diagonal, positions at 10 Hz (as GLOBAL_POSITION_INT)
        now[0] = step * 100_000_000
        d = step * 1.0
        trig.update_position(*_position(d * 0.6, d * 0.8))
        t = trig.poll(now[0])
        if t is not None:
            fired.append((d, t.reason))
    assert {r for _, r in fired} == {"distance"}, "no time triggers while distance triggering"
    gaps = [b - a for (a, _), (b, _) in itertools.pairwise(fired)]
    assert fired[0][0] == 0.0, "param3 = 1: one frame set at once"
    assert 1000 / 16 <= len(fired) <= 1000 / 15 + 1
    assert all(15.0 <= g <= 16.0 for g in gaps), gaps[:10]

    trig.set_distance(0.0)  # DO_SET_CAM_TRIGG_DIST 0: back to the configured time mode
    assert trig.mode == "time"
    reasons = []
    for _ in range(40):  # 4 s standing still
        now[0] += 100_000_000
        t = trig.poll(now[0])
        if t is not None:
            reasons.append(t.reason)
    assert reasons.count("time") == pytest.approx(8, abs=1)


def test_distance_needs_movement_and_rejects_negative() -> None:
    now = [0]
    trig = TriggerScheduler(TriggerSettings(mode="command"), now_ns=lambda: now[0])
    trig.set_distance(10.0)
    for step in range(50):  # hovering: no distance, no trigger after the first position
        now[0] = step * 100_000_000
        trig.update_position(*_position(0.0, 0.0))
        trig.poll(now[0])
    assert trig.stats.by_reason["distance"] == 1
    with pytest.raises(ValueError, match=">= 0"):
        trig.set_distance(-1.0)
