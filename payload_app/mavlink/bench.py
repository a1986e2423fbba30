"""``payload-app bench mavlink``: receive throughput and time-sync accuracy.

* ``rx``: packets per second through the real parser and dispatcher of a
  :class:`~payload_app.mavlink.link.MavlinkLink` (one datagram per packet, as over UDP), with a
  counting subscriber and with a :class:`TelemetryHistory` attached, on one core.
* ``timesync``: convergence time and offset error of :class:`TimeSync` against a simulated
  autopilot clock (:class:`ClockPeer`; the simulator's ``sitl.clock_peer.SimulatedClockPeer``,
  passed in by ``sitl.bench.mavlink``, the installed ``mavlink`` target) over real UDP on
  127.0.0.1 with 5 ms +- 2 ms one-way delay and 5 % loss each way, with ``max_rtt_ms`` 20 (and,
  unless quick, the default 10, which rejects most samples under this delay). Without a peer
  (the product alone) only ``rx`` runs.
"""

from __future__ import annotations

import asyncio
import math
import statistics
import time
from types import ModuleType
from typing import Any, Protocol

from payload_app.mavlink.dialect import load_dialect
from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings, TelemetrySettings, TimeSyncSettings
from payload_app.mavlink.telemetry import TelemetryHistory
from payload_app.mavlink.timesync import TimeSync


class ClockPeer(Protocol):
    """A simulated autopilot on 127.0.0.1 whose boot clock is ``monotonic_ns() - origin_ns``."""

    port: int

    async def open(self) -> ClockPeer: ...

    def close(self) -> None: ...


class ClockPeerFactory(Protocol):
    def __call__(self, dialect: ModuleType, *, origin_ns: int, seed: int) -> ClockPeer: ...


def _telemetry_packets(dialect: Any, count: int) -> list[bytes]:
    mav = dialect.MAVLink(None, 1, 1)
    out = [bytes(dialect.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(mav))]
    for i in range(count):
        t_ms = 1000 + i * 4
        kind = i % 10
        if kind < 5:
            a = 0.001 * i
            msg = dialect.MAVLink_attitude_quaternion_message(t_ms, math.cos(a), 0.0, 0.0, math.sin(a), 0.0, 0.0, 0.1)
        elif kind < 9:
            msg = dialect.MAVLink_attitude_message(t_ms, 0.01, 0.02, 0.001 * i, 0.0, 0.0, 0.1)
        else:
            lat = 473977420 + i
            msg = dialect.MAVLink_global_position_int_message(t_ms, lat, 85455940, 588000, 100000, 100, 0, 0, 0)
        mav.seq = (mav.seq + 1) % 256
        out.append(bytes(msg.pack(mav)))
    return out


def _rx_rate(packets: list[bytes], with_history: bool) -> dict[str, float]:
    link = MavlinkLink(LinkSettings(url="udpout:127.0.0.1:9", message_rates_hz={}))
    received = [0]
    link.subscribe("*", lambda m: received.__setitem__(0, received[0] + 1))
    if with_history:
        TelemetryHistory(TelemetrySettings()).attach(link)
    t0 = time.perf_counter()
    for packet in packets:
        link.feed(packet)
    elapsed = time.perf_counter() - t0
    assert received[0] == len(packets), (received[0], len(packets))
    return {"packets": len(packets), "seconds": round(elapsed, 4), "packets_per_s": round(len(packets) / elapsed)}


async def _timesync_run(
    clock_peer: ClockPeerFactory, max_rtt_ms: float, rate_hz: float, settle_s: float, timeout_s: float, seed: int
) -> dict[str, Any]:
    dialect = load_dialect()
    origin_ns = time.monotonic_ns() - 987_654_321_000
    peer = await clock_peer(dialect, origin_ns=origin_ns, seed=seed).open()
    settings = TimeSyncSettings(rate_hz=rate_hz, max_rtt_ms=max_rtt_ms)
    try:
        link_settings = LinkSettings(url=f"udpout:127.0.0.1:{peer.port}", heartbeat_hz=10.0, message_rates_hz={})
        async with MavlinkLink(link_settings, dialect=dialect) as link:
            if not await link.wait_autopilot(3.0):
                return {"error": "simulated autopilot not found"}
            async with TimeSync(settings).attach(link) as ts:
                t0 = time.monotonic()
                while not ts.converged and time.monotonic() - t0 < timeout_s:
                    await asyncio.sleep(0.02)
                if not ts.converged:
                    return {"converged": False, "max_rtt_ms": max_rtt_ms, "samples": ts.status().samples}
                converge_s = time.monotonic() - t0
                errors_ms = []
                t_end = time.monotonic() + settle_s
                while time.monotonic() < t_end:
                    errors_ms.append((ts.status().offset_ns - origin_ns) / 1e6)  # type: ignore[operator]
                    await asyncio.sleep(0.05)
                st = ts.status()
    finally:
        peer.close()
    return {
        "max_rtt_ms": max_rtt_ms,
        "rate_hz": rate_hz,
        "converged": True,
        "convergence_s": round(converge_s, 2),
        "error_at_convergence_ms": round(errors_ms[0], 3),
        "error_after_convergence_max_abs_ms": round(max(abs(e) for e in errors_ms), 3),
        "error_after_convergence_rms_ms": round(math.sqrt(statistics.fmean(e * e for e in errors_ms)), 3),
        "rtt_median_ms": round(st.rtt_median_ms or 0.0, 2),
        "rejected_rtt": st.rejected_rtt,
        "samples": st.samples,
    }


def run(quick: bool, clock_peer: ClockPeerFactory | None = None) -> dict[str, Any]:
    """Numbers for ``payload-app bench mavlink`` (``quick``: fewer packets, faster TIMESYNC);
    the time-sync part needs ``clock_peer`` (see the module doc)."""
    dialect = load_dialect()
    packets = _telemetry_packets(dialect, 5_000 if quick else 50_000)
    results: dict[str, Any] = {
        "rx_dispatch": _rx_rate(packets, with_history=False),
        "rx_dispatch_with_telemetry_history": _rx_rate(packets, with_history=True),
    }
    if clock_peer is None:
        return results
    results["timesync_conditions"] = "5 ms +- 2 ms one-way delay (uniform) and 5 % loss each way, real UDP"
    rate_hz = 100.0 if quick else 50.0
    settle_s = 1.0 if quick else 5.0
    results["timesync"] = [
        asyncio.run(_timesync_run(clock_peer, max_rtt, rate_hz, settle_s, timeout_s=20.0 if quick else 90.0, seed=i))
        for i, max_rtt in enumerate((20.0,) if quick else (10.0, 20.0))
    ]
    return results
