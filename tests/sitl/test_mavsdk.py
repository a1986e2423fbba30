"""Independent conformance check: MAVSDK (its own C library) finds the stub through the hub."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import mavsdk
import pytest
from mavsdk.plugins.telemetry import Telemetry

from sitl.autopilot.stub import AutopilotStub
from sitl.hub import UdpHub
from sitl.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "config" / "scenarios"


@pytest.fixture
def system_and_stub(free_udp_port: Any, request: pytest.FixtureRequest) -> Iterator[tuple[Any, AutopilotStub]]:
    scenario = load_scenario(SCENARIOS / request.param)
    with UdpHub("127.0.0.1", free_udp_port()) as hub, AutopilotStub(scenario, port=hub.port, seed=5) as stub:
        config = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        sdk = mavsdk.Mavsdk(config)
        try:
            assert sdk.add_any_connection(f"udpout://127.0.0.1:{hub.port}") == mavsdk.ConnectionResult.SUCCESS
            system = sdk.first_autopilot(10.0)
            assert system is not None, "MAVSDK did not discover the autopilot"
            yield system, stub
        finally:
            sdk.destroy()


@pytest.mark.parametrize(
    ("system_and_stub", "autopilot", "vehicle"),
    [("demo.toml", "ARDUPILOT", "MULTICOPTER"), ("px4_plane.toml", "PX4", "FIXED_WING")],
    indirect=["system_and_stub"],
)
def test_mavsdk_discovers_autopilot_and_reads_position(
    system_and_stub: tuple[Any, AutopilotStub], autopilot: str, vehicle: str
) -> None:
    system, stub = system_and_stub
    assert system.get_system_id() == 1
    assert system.is_connected()
    assert system.autopilot_type() == mavsdk.Autopilot[autopilot]
    assert system.vehicle_type() == mavsdk.Vehicle[vehicle]
    telemetry = Telemetry(system)
    positions: list[Any] = []
    got = threading.Event()

    def on_position(position: Any, _user_data: Any) -> None:
        positions.append(position)
        got.set()

    handle = telemetry.subscribe_position(on_position)
    try:
        assert got.wait(5.0), "no position from MAVSDK"
    finally:
        telemetry.unsubscribe_position(handle)
    p = positions[-1]
    truth = stub.trajectory.state_at(stub.sim_time_now())
    assert p.latitude_deg == pytest.approx(truth.lat_deg, abs=1e-4)
    assert p.longitude_deg == pytest.approx(truth.lon_deg, abs=1e-4)
    assert p.relative_altitude_m == pytest.approx(truth.alt_rel_home_m, abs=5.0)
    assert p.absolute_altitude_m == pytest.approx(truth.alt_amsl_m, abs=5.0)
