"""Trigger scheduler: time cadence and stalls, distance, commands, time stamps through a clock mapper."""

from __future__ import annotations

import asyncio

import pytest

from payload_app.sensors.clock import ClockMapper, Stamper
from payload_app.sensors.settings import TriggerSettings
from payload_app.sensors.trigger import TriggerScheduler

MS = 1_000_000


class FakeClock:
    """A settable local clock (ns) for the pure scheduler core."""

    def __init__(self) -> None:
        self.t = 10_000 * MS

    def __call__(self) -> int:
        return self.t


class OffsetMapper:
    """A ClockMapper: boot_ms = (mono_ns - origin) / 1e6, None before sync; settable to simulate a reboot."""

    def __init__(self, origin_ns: int | None) -> None:
        self.origin_ns = origin_ns

    def boot_ms_from_mono_ns(self, t_mono_ns: int) -> float | None:
        return None if self.origin_ns is None else (t_mono_ns - self.origin_ns) / 1e6


def _run(sched: TriggerScheduler, clock: FakeClock, until_ms: int, step_ms: int = 1) -> list[int]:
    fired = []
    end = clock.t + until_ms * MS
    while clock.t < end:
        trig = sched.poll(clock.t)
        if trig is not None:
            fired.append(trig.t_mono_ns)
        clock.t += step_ms * MS
    return fired


def test_time_mode_keeps_cadence_and_resyncs_after_a_stall() -> None:
    clock = FakeClock()
    sched = TriggerScheduler(TriggerSettings(rate_hz=50), now_ns=clock)
    t0 = clock.t
    fired = _run(sched, clock, 200)
    assert [(t - t0) // MS for t in fired] == [0, 20, 40, 60, 80, 100, 120, 140, 160, 180]
    clock.t += 500 * MS  # the loop stalled for half a second
    burst = _run(sched, clock, 30)
    assert len(burst) == 2 and sched.stats.missed >= 20  # no burst of 25 triggers, missed counted
    assert burst[1] - burst[0] == 20 * MS  # cadence re-anchored at the present


def test_distance_mode_fires_every_n_metres() -> None:
    clock = FakeClock()
    sched = TriggerScheduler(TriggerSettings(mode="distance", distance_m=10.0, min_interval_ms=0), now_ns=clock)
    fired = []
    metre_deg = 1.0 / 111_195.0  # about one metre of latitude
    for north_m in (0.0, 4.0, 9.0, 10.5, 15.0, 21.0):
        sched.update_position(47.0 + north_m * metre_deg, 8.0, 500.0)
        trig = sched.poll(clock.t)
        fired.append(trig is not None)
        clock.t += 100 * MS
    assert fired == [True, False, False, True, False, True]
    with pytest.raises(ValueError, match="not a valid WGS84"):
        sched.update_position(95.0, 8.0, 500.0)


def test_commanded_capture_count_interval_and_stop() -> None:
    clock = FakeClock()
    sched = TriggerScheduler(TriggerSettings(mode="command"), now_ns=clock)
    assert _run(sched, clock, 100) == []
    sched.start_capture(interval_s=0.1, count=3)
    t0 = clock.t
    fired = _run(sched, clock, 1000)
    assert [(t - t0) // MS for t in fired] == [0, 100, 200] and not sched.capturing
    sched.start_capture(interval_s=0.05, count=0)  # until stopped
    assert len(_run(sched, clock, 500)) == 10
    sched.stop_capture()
    sched.stop_capture()  # harmless repeat
    assert _run(sched, clock, 200) == []
    sched.start_capture(interval_s=0.0, count=1)
    trig = sched.poll(clock.t)
    assert trig is not None and trig.capture and trig.reason == "command"


def test_command_overrides_time_mode_then_time_resumes() -> None:
    clock = FakeClock()
    sched = TriggerScheduler(TriggerSettings(rate_hz=10), now_ns=clock)
    _run(sched, clock, 50)
    sched.start_capture(interval_s=0.03, count=2)
    reasons = []
    for _ in range(300):
        trig = sched.poll(clock.t)
        if trig is not None:
            reasons.append(trig.reason)
        clock.t += MS
    assert reasons[:2] == ["command", "command"] and set(reasons[2:]) == {"time"}


@pytest.mark.parametrize(
    ("interval_s", "count", "needle"),
    [(0.1, -1, "count must be >= 0"), (-1.0, 2, "interval must be >= 0"), (0.0, 5, "only allowed for a single")],
)
def test_bad_capture_commands(interval_s: float, count: int, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        TriggerScheduler(TriggerSettings()).start_capture(interval_s, count)


def test_min_interval_defers_rather_than_loses() -> None:
    clock = FakeClock()
    sched = TriggerScheduler(TriggerSettings(mode="command", min_interval_ms=50), now_ns=clock)
    sched.start_capture(0.0, 1)
    assert sched.poll(clock.t) is not None
    clock.t += 10 * MS
    sched.start_capture(0.0, 1)
    assert sched.poll(clock.t) is None  # too soon
    assert sched.next_due_ns(clock.t) == clock.t + 40 * MS
    clock.t += 40 * MS
    assert sched.poll(clock.t) is not None


def test_stamps_through_a_clock_mapper_and_jumps() -> None:
    clock = FakeClock()
    mapper = OffsetMapper(origin_ns=None)
    assert isinstance(mapper, ClockMapper)
    unix = {"ns": 1_700_000_000 * 10**9}
    stamper = Stamper(mapper, unix_ns=lambda: unix["ns"] + clock.t, mono_ns=clock)
    sched = TriggerScheduler(TriggerSettings(rate_hz=10), now_ns=clock, stamper=stamper)
    first = sched.poll(clock.t)
    assert first is not None and first.t_boot_ms is None  # not synchronised yet
    assert first.t_unix_s == pytest.approx(1_700_000_000 + clock.t / 1e9)
    mapper.origin_ns = clock.t - 60_000 * MS  # sync: autopilot booted 60 s ago
    clock.t += 100 * MS
    second = sched.poll(clock.t)
    assert second is not None and second.t_boot_ms == pytest.approx(60_100.0)
    mapper.origin_ns = clock.t  # autopilot rebooted
    unix["ns"] += 5 * 10**9  # and NTP stepped UTC by 5 s
    clock.t += 100 * MS
    third = sched.poll(clock.t)
    assert third is not None and third.t_boot_ms == pytest.approx(100.0)
    assert stamper.boot_jumps == 1 and stamper.unix_jumps == 1


def test_async_driver_paces_real_time() -> None:
    async def main() -> list[int]:
        sched = TriggerScheduler(TriggerSettings(rate_hz=100))
        return [(await sched.next()).t_mono_ns for _ in range(6)]

    times = asyncio.run(main())
    span_ms = (times[-1] - times[0]) / 1e6
    assert times == sorted(times) and 45.0 <= span_ms <= 500.0, span_ms  # 5 periods of 10 ms (loaded CPU)


class GpsTimeMapper(OffsetMapper):
    """A mapper that also knows UTC (as TimeSync does from SYSTEM_TIME)."""

    def unix_s_from_boot_ms(self, t_boot_ms: float) -> float | None:
        return 1_800_000_000.0 + t_boot_ms / 1e3


def test_utc_from_the_autopilot_when_the_mapper_has_it() -> None:
    clock = FakeClock()
    stamper = Stamper(GpsTimeMapper(origin_ns=clock.t), unix_ns=lambda: 0, mono_ns=clock)
    clock.t += 2_000 * MS
    assert stamper.stamp(clock.t).t_unix_s == pytest.approx(1_800_000_002.0)
    assert Stamper(None, unix_ns=lambda: 5 * 10**9, mono_ns=clock).stamp(clock.t).t_unix_s == pytest.approx(5.0)
