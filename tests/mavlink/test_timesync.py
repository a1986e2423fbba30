"""Time sync against a jittery, lossy autopilot clock over real UDP; PX4 filter behaviour."""

from __future__ import annotations

import asyncio
import time
from typing import Any

import pytest

from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings, TimeSyncSettings
from payload_app.mavlink.timesync import TimeSync
from payload_app.mavlink.timesync_filter import OffsetFilter, SampleOutcome
from tests.mavlink.clock_peer import JitteryClockAutopilot
from tests.mavlink.peers import FakeAutopilot, UdpPeer, mavcommon, wait_for

FAST = TimeSyncSettings(rate_hz=100.0, max_rtt_ms=20.0)


def test_converges_within_1ms_under_jitter_and_loss_and_resets_on_reboot() -> None:
    peer = JitteryClockAutopilot(delay_ms=5.0, jitter_ms=2.0, loss=0.05, seed=1)
    peer.start()

    async def main() -> None:
        link_settings = LinkSettings(url=f"udpout:127.0.0.1:{peer.port}", heartbeat_hz=10.0, message_rates_hz={})
        async with MavlinkLink(link_settings) as link:
            assert await link.wait_autopilot(2.0)
            ts = TimeSync(FAST).attach(link)
            async with ts:
                t0 = time.monotonic()
                assert await wait_for(lambda: ts.converged, 8.0, step_s=0.05)
                converge_s = time.monotonic() - t0
                st = ts.status()
                assert st.offset_ns is not None
                assert abs(st.offset_ns - peer.origin_ns) < 1e6, (st.offset_ns - peer.origin_ns) / 1e6
                assert 6.0 < st.rtt_median_ms < 14.0  # type: ignore[operator]
                now_ns = time.monotonic_ns()
                boot_ms = ts.boot_ms_from_mono_ns(now_ns)
                assert boot_ms is not None and abs(boot_ms - (now_ns - peer.origin_ns) / 1e6) < 1.0
                assert ts.mono_ns_from_boot_ms(boot_ms) == pytest.approx(now_ns, abs=1000)
                assert st.utc_source == "local_clock"
                assert converge_s < 6.0

                peer.reboot()
                assert await wait_for(lambda: ts.status().resets >= 1, 2.0, step_s=0.02)
                assert ts.boot_ms_from_mono_ns(time.monotonic_ns()) is None  # not converged again yet
                assert await wait_for(lambda: ts.converged, 8.0, step_s=0.05)
                st = ts.status()
                assert abs(st.offset_ns - peer.origin_ns) < 1e6  # type: ignore[operator]

    try:
        asyncio.run(main())
    finally:
        peer.stop()


def test_answers_requests_and_ignores_foreign_replies() -> None:
    async def main() -> None:
        ap = await FakeAutopilot(sysid=7).start()
        try:
            settings = LinkSettings(url=f"udpout:127.0.0.1:{ap.port}", heartbeat_hz=10.0, message_rates_hz={})
            async with MavlinkLink(settings) as link:
                assert await link.wait_autopilot(2.0)
                ts = TimeSync(TimeSyncSettings(rate_hz=50.0)).attach(link)
                async with ts:
                    ap.send(mavcommon.MAVLink_timesync_message(0, 4242))
                    assert await wait_for(lambda: any(m.ts1 == 4242 for m in ap.of_type("TIMESYNC")), 2.0)
                    reply = next(m for m in ap.of_type("TIMESYNC") if m.ts1 == 4242)
                    assert abs(reply.tc1 - time.monotonic_ns()) < 1e9
                    assert await wait_for(lambda: ts.status().requests_sent >= 3, 2.0)
                    request = next(m for m in ap.of_type("TIMESYNC") if m.tc1 == 0)
                    # A reply from another system echoing our ts1 must not be matched.
                    other = UdpPeer(8, 1, remote=ap.remote)
                    other.transport = ap.transport
                    other.send(mavcommon.MAVLink_timesync_message(1_000_000, request.ts1))
                    # A reply with a ts1 we never sent must not be matched either.
                    ap.send(mavcommon.MAVLink_timesync_message(1_000_000, 12345))
                    await asyncio.sleep(0.1)
                    assert ts.status().replies_matched == 0
                    # The true autopilot echoing our ts1 is matched.
                    ap.send(mavcommon.MAVLink_timesync_message(1_000_000, request.ts1))
                    assert await wait_for(lambda: ts.status().replies_matched == 1, 1.0)
        finally:
            ap.close()

    asyncio.run(main())


def test_system_time_gives_utc() -> None:
    ts = TimeSync(TimeSyncSettings())
    assert ts.unix_s_from_boot_ms(1000.0) is None and ts.utc_source is None
    msg: Any = mavcommon.MAVLink_system_time_message(1_700_000_000_000_000, 5000)
    ts.handle_system_time(msg)
    assert ts.utc_source == "autopilot_system_time"
    assert ts.unix_s_from_boot_ms(6000.0) == pytest.approx(1_700_000_001.0)
    ts.handle_system_time(mavcommon.MAVLink_system_time_message(0, 7000))  # no GPS time: keep the last
    assert ts.unix_s_from_boot_ms(6000.0) == pytest.approx(1_700_000_001.0)


def _filter(**kw: Any) -> OffsetFilter:
    return OffsetFilter(TimeSyncSettings(**kw))


def test_filter_rejects_high_rtt() -> None:
    f = _filter()
    assert f.add(1e6, rtt_ns=10e6) is SampleOutcome.HIGH_RTT
    assert f.add(1e6, rtt_ns=9.9e6) is SampleOutcome.ACCEPTED
    assert f.samples == 1 and f.rejected_rtt == 1 and f.offset_ns == 1e6


def test_filter_resets_after_consecutive_high_deviations() -> None:
    f = _filter(convergence_window=10)
    for _ in range(10):
        f.add(5e6, rtt_ns=1e6)
    assert f.converged and f.offset_ns == pytest.approx(5e6)
    for i in range(4):
        assert f.add(500e6, rtt_ns=1e6) is SampleOutcome.HIGH_DEVIATION, i
    assert f.add(5e6, rtt_ns=1e6) is SampleOutcome.ACCEPTED  # a good sample breaks the run
    outcomes = [f.add(500e6, rtt_ns=1e6) for _ in range(5)]
    assert outcomes[-1] is SampleOutcome.RESET and f.resets == 1 and not f.converged
    assert f.add(500e6, rtt_ns=1e6) is SampleOutcome.ACCEPTED and f.offset_ns == 500e6


def test_filter_tracks_drift_with_skew() -> None:
    f = _filter()
    drift_ns_per_sample = 1000.0  # 1 us per sample (10 ppm at 10 Hz)
    for i in range(600):
        f.add(1e9 + i * drift_ns_per_sample, rtt_ns=1e6)
    assert f.skew_ns == pytest.approx(drift_ns_per_sample, rel=0.05)
    assert f.offset_ns == pytest.approx(1e9 + 599 * drift_ns_per_sample, abs=20e3)
