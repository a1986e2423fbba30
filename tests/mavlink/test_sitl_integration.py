"""The link, time sync and telemetry history against the SITL autopilot stub through the hub."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from payload_app.mavlink.health import AutopilotState
from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings, TelemetrySettings, TimeSyncSettings
from payload_app.mavlink.telemetry import TelemetryHistory, TelemetryUnavailable
from payload_app.mavlink.timesync import TimeSync
from payload_app.tomlcompat import tomllib
from sitl.autopilot import stub as stub_module
from sitl.hub import UdpHub
from sitl.scenario import scenario_from_mapping
from tests.mavlink.peers import wait_for

DEMO = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "demo.toml"


@pytest.fixture
def hub(free_udp_port: Callable[[], int]) -> Iterator[UdpHub]:
    with UdpHub("127.0.0.1", free_udp_port()) as h:
        yield h


@pytest.fixture
def stub(hub: UdpHub) -> Iterator[Any]:
    data = tomllib.loads(DEMO.read_text())
    data["faults"] = {"latency_ms": 0.0, "jitter_ms": 0.0, "loss_fraction": 0.0}  # symmetric path
    with stub_module.AutopilotStub(scenario_from_mapping(data), port=hub.port, seed=3) as s:
        yield s


def test_link_timesync_and_telemetry_against_the_stub(hub: UdpHub, stub: Any) -> None:
    async def main() -> None:
        settings = LinkSettings(
            url=f"udpout:127.0.0.1:{hub.port}",
            heartbeat_hz=5.0,
            message_rates_hz={"ATTITUDE_QUATERNION": 50.0, "GLOBAL_POSITION_INT": 20.0},
        )
        events: list[AutopilotState] = []
        async with MavlinkLink(settings) as link:
            link.on_autopilot_state(lambda e: events.append(e.state))
            hist = TelemetryHistory(TelemetrySettings()).attach(link)
            async with TimeSync(TimeSyncSettings(rate_hz=100.0)).attach(link) as ts:
                assert await link.wait_autopilot(3.0)
                assert link.system_id == stub.scenario.autopilot.system_id
                ack = await link.request_message_interval("ATTITUDE", 20.0)
                assert ack.accepted
                assert await wait_for(lambda: ts.converged, 8.0, step_s=0.05)
                now = time.monotonic_ns()
                error_ms = ts.boot_ms_from_mono_ns(now) - stub.boot_ms_from_mono_ns(now)  # type: ignore[operator]
                assert abs(error_ms) < 1.0, error_ms
                positions: list[Any] = []
                link.subscribe("GLOBAL_POSITION_INT", positions.append)
                await asyncio.sleep(1.0)
                assert 15 <= len(positions) <= 25  # the requested 20 Hz

                att_err, pos_err = [], []
                for truth in stub.truth[-150:-10]:
                    st = hist.state_at(truth.t_boot_ms)
                    est = Rotation.from_quat(st.q_ned_frd, scalar_first=True)
                    true = Rotation.from_quat(truth.q_ned_frd, scalar_first=True)
                    att_err.append(np.degrees((true.inv() * est).magnitude()))
                    est_ned = _ned(st.lat_deg, st.lon_deg, st.alt_amsl_m, stub)
                    pos_err.append(float(np.hypot(*np.subtract(est_ned, truth.pos_ned_m)[:2])))
                assert np.percentile(att_err, 95) < 0.25  # the stub adds 0.05 deg noise per axis
                assert max(pos_err) < 0.2
                before_reboot_ms = stub.truth[-1].t_boot_ms

                stub.reboot(silence_s=0.3)
                assert await wait_for(lambda: AutopilotState.REBOOTED in events, 4.0)
                assert ts.status().resets >= 1
                assert link.health().autopilot_reboots == 1
                assert await wait_for(lambda: ts.converged, 8.0, step_s=0.05)
                now = time.monotonic_ns()
                error_ms = ts.boot_ms_from_mono_ns(now) - stub.boot_ms_from_mono_ns(now)  # type: ignore[operator]
                assert abs(error_ms) < 1.0, error_ms
                with pytest.raises(TelemetryUnavailable):
                    hist.state_at(before_reboot_ms)  # the old boot epoch's history was cleared

    asyncio.run(main())


def _ned(lat: float, lon: float, alt: float, stub: Any) -> tuple[float, float, float]:
    import pymap3d

    o = stub.scenario.origin
    n, e, d = pymap3d.geodetic2ned(lat, lon, alt, o.lat_deg, o.lon_deg, o.alt_amsl_m)
    return float(n), float(e), float(d)

