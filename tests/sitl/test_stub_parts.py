"""The stub's parts on their own: delay line, stream scheduler, boot clock, params, URLs."""

from __future__ import annotations

import time

import numpy as np
import pytest

from sitl.autopilot.boot_clock import BootClock
from sitl.autopilot.delay_line import DelayLine
from sitl.autopilot.mavlink_common import mavlink
from sitl.autopilot.params import ParamTable
from sitl.autopilot.streams import StreamScheduler
from sitl.autopilot.transport import UdpUrl
from sitl.scenario import TelemetryRatesSettings

ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE


def test_delay_line_holds_packets_for_the_latency_and_keeps_order() -> None:
    line = DelayLine(np.random.default_rng(0), latency_ms=30.0, jitter_ms=20.0)
    start = time.monotonic_ns()
    for i in range(200):
        line.write(bytes([i]))
    assert line.pop_due(start + 29_000_000) == []
    released = line.pop_due(start + 10**9)
    assert released == [bytes([i]) for i in range(200)]  # jitter never reorders


def test_delay_line_loses_the_configured_fraction_and_clears() -> None:
    line = DelayLine(np.random.default_rng(1), loss_fraction=0.3)
    for _ in range(2000):
        line.write(b"x")
    assert line.lost == pytest.approx(600, abs=80)
    assert line.clear() == line.accepted
    assert line.next_due_mono_ns is None


def test_delay_line_rejects_bad_settings() -> None:
    line = DelayLine(np.random.default_rng(0))
    with pytest.raises(ValueError, match="latency_ms=-1"):
        line.set_latency(-1)
    with pytest.raises(ValueError, match=r"fraction=-0\.1"):
        line.set_loss(-0.1)


def test_stream_scheduler_follows_set_message_interval() -> None:
    sched = StreamScheduler(TelemetryRatesSettings(), now_mono_ns=0)
    assert sched.interval_us(ATTITUDE) == 20_000
    due = [t for t in range(0, 10**9, 10**6) if ATTITUDE in sched.pop_due(t)]
    assert len(due) == 50
    sched.set_interval(ATTITUDE, 100_000, now_mono_ns=0)
    assert sched.interval_us(ATTITUDE) == 100_000
    sched.set_interval(ATTITUDE, -1, now_mono_ns=0)
    assert sched.interval_us(ATTITUDE) == -1 and ATTITUDE not in sched.pop_due(10**10)
    sched.set_interval(ATTITUDE, 0, now_mono_ns=0)
    assert sched.interval_us(ATTITUDE) == 20_000
    with pytest.raises(ValueError, match="interval_us=-2"):
        sched.set_interval(ATTITUDE, -2, now_mono_ns=0)
    assert not sched.handles(mavlink.MAVLINK_MSG_ID_BATTERY_STATUS)
    assert sched.interval_us(mavlink.MAVLINK_MSG_ID_BATTERY_STATUS) == 0


def test_stream_scheduler_does_not_burst_after_a_stall() -> None:
    sched = StreamScheduler(TelemetryRatesSettings(), now_mono_ns=0)
    sched.pop_due(0)
    assert sched.pop_due(5 * 10**9).count(ATTITUDE) == 1
    assert ATTITUDE not in sched.pop_due(5 * 10**9 + 1)


def test_boot_clock_offsets_and_reboots() -> None:
    clock = BootClock(sim_start_mono_ns=10**12, boot_ms_at_start=123456.0)
    assert clock.boot_ms_from_mono_ns(10**12 + 2_500_000) == pytest.approx(123458.5)
    assert clock.sim_time_from_boot_ms(123456.0 + 4000.0) == pytest.approx(4.0)
    clock.reboot(at_mono_ns=10**12 + 10 * 10**9, boot_ms=0.0)
    assert clock.boot_ms_from_mono_ns(10**12 + 11 * 10**9) == pytest.approx(1000.0)
    assert clock.sim_time_from_boot_ms(1000.0) == pytest.approx(11.0)
    assert clock.reboots == 1


def test_param_table_is_real32_and_indexed() -> None:
    table = ParamTable({"A": 0.1, "B": 2.0})
    assert table.read("A", -1).value == float(np.float32(0.1))  # type: ignore[union-attr]
    assert table.read("", 1).name == "B"  # type: ignore[union-attr]
    assert table.read("", 2) is None and table.read("C", -1) is None
    assert table.set("B", 3.5).value == 3.5  # type: ignore[union-attr]
    assert table.set("C", 1.0) is None and len(table) == 2


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpout:127.0.0.1:14550", UdpUrl("udpout", "127.0.0.1", 14550)),
        ("udpout://127.0.0.1:14550", UdpUrl("udpout", "127.0.0.1", 14550)),
        ("udpin:0.0.0.0:14540", UdpUrl("udpin", "0.0.0.0", 14540)),
        ("udp:127.0.0.1:14540", UdpUrl("udpin", "127.0.0.1", 14540)),
    ],
)
def test_urls_parse(url: str, expected: UdpUrl) -> None:
    assert UdpUrl.parse(url) == expected


@pytest.mark.parametrize("url", ["tcp:127.0.0.1:5760", "udpout:127.0.0.1", "udpout:127.0.0.1:0", "udpout::14550"])
def test_bad_urls_are_named(url: str) -> None:
    with pytest.raises(ValueError, match="allowed udpout:HOST:PORT"):
        UdpUrl.parse(url)


def test_tick_states_are_the_exact_states_of_their_ticks_a_batch_at_a_time() -> None:
    """Each query gets the state of the latest 2 ms tick, equal to a single evaluation there;
    a batch stops where a new trajectory takes over, and a later take-over discards it."""
    from sitl.autopilot.flight_path import FlightPath, holding
    from sitl.autopilot.tick_states import TickStates
    from sitl.autopilot.trajectory import Trajectory
    from sitl.paths import DEFAULT_SCENARIO
    from sitl.scenario import load_scenario

    scenario = load_scenario(DEFAULT_SCENARIO)
    path = FlightPath(Trajectory(scenario))
    ticks = TickStates(path, tick_s=0.002, batch=100)
    times = 30.0 + np.cumsum(np.random.default_rng(2).uniform(0.0, 0.012, 300))  # ~1.8 s of queries
    for t in times:
        got = ticks.at_or_before(float(t))
        t_tick = np.floor(t / 0.002 + 1e-9) * 0.002
        assert got.t_s == pytest.approx(t_tick, abs=1e-9) and got.t_s <= t + 1e-9
        want = path.state_at(float(t_tick))
        assert got.q_ned_frd == pytest.approx(want.q_ned_frd, abs=1e-9)
        assert got.pos_ned_m == pytest.approx(want.pos_ned_m, abs=1e-6)
    assert ticks.evaluations <= 10  # ~1.8 s in batches of 0.2 s, not one evaluation per query
    hover = holding(scenario, 0, (5.0, 6.0, -40.0), armed_from_s=0.0)
    path.take_over(40.05, hover)  # planned ahead: the batch from 40.0 s must stop at it
    before = ticks.at_or_before(40.04)
    assert before.pos_ned_m == pytest.approx(path.state_at(40.04).pos_ned_m, abs=1e-6)
    after = ticks.at_or_before(40.06)
    assert after.pos_ned_m == pytest.approx((5.0, 6.0, -40.0), abs=1e-6)
    path.take_over(40.061, Trajectory(scenario))  # changed after the batch was computed
    assert ticks.at_or_before(40.07).pos_ned_m == pytest.approx(path.state_at(40.07).pos_ned_m, abs=1e-6)
