"""MAVSDK's mission_raw (an independent implementation of the mission protocol) against the stub.

MAVSDK imports the demo plan itself (``import_qgroundcontrol_mission``), uploads it, downloads it
back and starts it; our plan reader gives the same items, and a 100-item upload through the hub
is timed (target < 2 s).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import mavsdk
import pytest
from mavsdk.plugins.mission_raw import MissionRaw

from payload_app.missions.items import MavCmd, MissionItem
from payload_app.missions.plan_file import read_plan
from sitl.autopilot.stub import AutopilotStub
from sitl.hub import UdpHub
from sitl.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]
DEMO_PLAN = REPO / "config" / "missions" / "demo.plan"
UPLOAD_100_MAX_S = 2.0


def ours(item: Any) -> MissionItem:
    """A MAVSDK mission_raw item as our value type."""
    return MissionItem(seq=item.seq, command=item.command, frame=item.frame, param1=item.param1,
                       param2=item.param2, param3=item.param3, param4=item.param4, x=item.x, y=item.y, z=item.z,
                       current=item.current, autocontinue=item.autocontinue, mission_type=item.mission_type)


def theirs(item: MissionItem) -> Any:
    from mavsdk.plugins.mission_raw import MissionItem as RawItem

    return RawItem(item.seq, item.frame, item.command, item.current, item.autocontinue, item.param1, item.param2,
                   item.param3, item.param4, item.x, item.y, item.z, item.mission_type)


@pytest.fixture
def sdk_and_stub(free_udp_port: Any) -> Iterator[tuple[Any, AutopilotStub]]:
    scenario = load_scenario(REPO / "config" / "scenarios" / "demo.toml")
    # no simulated link delay: the protocol's own speed (the demo's 5 ms + jitter adds ~0.6 s per 100 items)
    scenario = scenario.model_copy(update={"faults": scenario.faults.model_copy(update={"latency_ms": 0.0,
                                                                                        "jitter_ms": 0.0})})
    with UdpHub("127.0.0.1", free_udp_port()) as hub, \
            AutopilotStub(scenario, port=hub.port, seed=3, hold_until_mission=True) as stub:
        sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        try:
            assert sdk.add_any_connection(f"udpout://127.0.0.1:{hub.port}") == mavsdk.ConnectionResult.SUCCESS
            system = sdk.first_autopilot(10.0)
            assert system is not None, "MAVSDK did not discover the autopilot"
            yield MissionRaw(system), stub
        finally:
            sdk.destroy()


def test_mavsdk_imports_uploads_downloads_and_starts_the_demo_plan(sdk_and_stub: tuple[Any, AutopilotStub]) -> None:
    raw, stub = sdk_and_stub
    imported = raw.import_qgroundcontrol_mission(str(DEMO_PLAN))
    expected = read_plan(DEMO_PLAN).for_autopilot(3)  # ArduPilot: home at item 0, as MAVSDK inserts it
    assert [ours(it) for it in imported.mission_items] == expected
    raw.upload_mission(imported.mission_items)
    assert list(stub.missions.items) == expected
    downloaded = [ours(it) for it in raw.download_mission()]
    assert downloaded == expected

    progress: list[tuple[int, int]] = []
    seen = threading.Event()

    def on_progress(p: Any, _user: Any) -> None:
        progress.append((p.current, p.total))
        if p.current >= 2:
            seen.set()

    handle = raw.subscribe_mission_progress(on_progress)
    try:
        raw.start_mission()  # MAVSDK sets the AUTO mode; the airborne stub flies from item 1
        assert stub.missions.mode == "auto"
        assert seen.wait(20.0), f"no mission progress past the take-off: {progress}"
    finally:
        raw.unsubscribe_mission_progress(handle)
    assert progress[-1][1] == len(expected)
    assert [seq for _, seq in stub.missions.reached][:1] == [1]


def test_mavsdk_uploads_100_items_through_the_hub_in_under_2_s(sdk_and_stub: tuple[Any, AutopilotStub]) -> None:
    raw, stub = sdk_and_stub
    o = stub.scenario.origin
    items = [MissionItem(0, MavCmd.NAV_WAYPOINT, x=round(o.lat_deg * 1e7), y=round(o.lon_deg * 1e7), z=o.alt_amsl_m,
                         frame=5)]
    items += [MissionItem(i, MavCmd.NAV_WAYPOINT, x=round(o.lat_deg * 1e7) + 100 * i, y=round(o.lon_deg * 1e7),
                          z=50.0, current=int(i == 1)) for i in range(1, 100)]
    t0 = time.monotonic()
    raw.upload_mission([theirs(it) for it in items])
    elapsed_s = time.monotonic() - t0
    print(f"MAVSDK upload of 100 items through the hub: {elapsed_s * 1000:.0f} ms "
          f"(stub: {stub.missions.protocol.uploads[-1].duration_s * 1000:.0f} ms from MISSION_COUNT to ACK)")
    assert list(stub.missions.items) == items
    assert elapsed_s < UPLOAD_100_MAX_S
