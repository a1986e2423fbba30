"""The stub's mission protocol over real UDP through the hub, driven by a raw pymavlink ground station.

Bad input: a missing item (timeout), an out-of-order item and an unknown command each get their
MAV_MISSION_RESULT and leave the previously stored mission intact. Also: legacy MISSION_REQUEST
download, clear, set current, and flying a short mission (MISSION_CURRENT, MISSION_ITEM_REACHED,
arm + MISSION_START / AUTO mode with the firmware's custom mode).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pymap3d
import pytest

from payload_app.missions.items import MavCmd, MavFrame, MissionItem, MissionResult
from sitl.autopilot.stub import AutopilotStub
from sitl.hub import UdpHub
from sitl.scenario import Scenario, load_scenario
from tests.sitl.ground import GroundPeer

SCENARIOS = Path(__file__).resolve().parents[2] / "config" / "scenarios"


def plan_scenario(name: str = "demo.toml", **autopilot: Any) -> Scenario:
    sc = load_scenario(SCENARIOS / name)
    ap = sc.autopilot.model_copy(update={"mission_retry_s": 0.2, "mission_timeout_s": 1.0, **autopilot})
    faults = sc.faults.model_copy(update={"latency_ms": 0.0, "jitter_ms": 0.0})
    return sc.model_copy(update={"autopilot": ap, "faults": faults})


def waypoint(sc: Scenario, seq: int, north_m: float, east_m: float, alt_m: float, **kw: Any) -> MissionItem:
    o = sc.origin
    lat, lon, _ = pymap3d.ned2geodetic(north_m, east_m, 0.0, o.lat_deg, o.lon_deg, o.alt_amsl_m)
    return MissionItem(seq, MavCmd.NAV_WAYPOINT, x=round(lat * 1e7), y=round(lon * 1e7), z=alt_m, **kw)


def short_mission(sc: Scenario) -> list[MissionItem]:
    return [waypoint(sc, 0, 0, 0, 0), MissionItem(1, MavCmd.NAV_TAKEOFF, z=88.0), waypoint(sc, 2, 12, 0, 88),
            waypoint(sc, 3, 12, 12, 88, param2=3.0)]


@pytest.fixture
def rig(free_udp_port: Any) -> Iterator[tuple[AutopilotStub, GroundPeer]]:
    sc = plan_scenario()
    with UdpHub("127.0.0.1", free_udp_port()) as hub, \
            AutopilotStub(sc, port=hub.port, seed=1, hold_until_mission=True) as stub:
        gcs = GroundPeer(hub.port)
        assert gcs.wait_for("HEARTBEAT", 3.0) is not None
        try:
            yield stub, gcs
        finally:
            gcs.close()


def collect(gcs: GroundPeer, seconds: float) -> list[tuple[float, Any]]:
    """Messages for ``seconds``, heartbeating every 2 s so that the hub keeps us."""
    out: list[tuple[float, Any]] = []
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
        out += gcs.collect(min(2.0, left))
    return out


def send_item(gcs: GroundPeer, it: MissionItem) -> None:
    gcs.mav.mission_item_int_send(1, 1, *it.int_fields())


def upload(gcs: GroundPeer, items: list[MissionItem]) -> Any:
    """A well-behaved upload; returns the final MISSION_ACK.

    Like a real ground station it first hears the autopilot's heartbeat: until the hub has seen
    both peers it has nowhere to forward the MISSION_COUNT to (a fresh hub drops it).
    """
    assert gcs.wait_for("HEARTBEAT", 5.0, where=lambda m: m.get_srcSystem() == 1) is not None, "no autopilot heartbeat"
    gcs.drain()
    gcs.mav.mission_count_send(1, 1, len(items), 0)
    while True:
        msg = gcs.conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=2.0)
        if msg is None or msg.get_type() == "MISSION_ACK":
            return msg
        send_item(gcs, items[msg.seq])


def test_upload_and_download_round_trip_int_and_legacy(rig: tuple[AutopilotStub, GroundPeer]) -> None:
    stub, gcs = rig
    items = short_mission(stub.scenario)
    ack = upload(gcs, items)
    assert ack is not None and ack.type == MissionResult.ACCEPTED
    assert list(stub.missions.items) == items
    gcs.mav.mission_request_list_send(1, 1, 0)
    assert gcs.wait_for("MISSION_COUNT", 2.0).count == len(items)
    gcs.mav.mission_request_int_send(1, 1, 2, 0)
    got = gcs.wait_for("MISSION_ITEM_INT", 2.0)
    assert MissionItem.from_message(got) == items[2]
    gcs.mav.mission_request_send(1, 1, 3, 0)  # legacy request: float degrees
    legacy = gcs.wait_for("MISSION_ITEM", 2.0)
    assert legacy.frame == MavFrame.GLOBAL_RELATIVE_ALT
    assert legacy.x == pytest.approx(items[3].lat_deg, abs=5e-6)  # float32 degrees: why MISSION_ITEM_INT exists
    assert (legacy.seq, legacy.command, legacy.z, legacy.param2) == (3, items[3].command, 88.0, 3.0)
    gcs.mav.mission_request_int_send(1, 1, 9, 0)
    assert gcs.wait_for("MISSION_ACK", 2.0).type == MissionResult.INVALID_SEQUENCE


def test_missing_item_times_out_with_retries_and_keeps_old_mission(rig: tuple[AutopilotStub, GroundPeer]) -> None:
    stub, gcs = rig
    old = short_mission(stub.scenario)
    assert upload(gcs, old).type == MissionResult.ACCEPTED
    new = short_mission(stub.scenario)[:3]
    gcs.drain()
    gcs.mav.mission_count_send(1, 1, 3, 0)
    requests: list[int] = []
    ack = None
    end = time.monotonic() + 3.0
    while ack is None and time.monotonic() < end:
        msg = gcs.conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=0.1)
        if msg is None:
            continue
        if msg.get_type() == "MISSION_ACK":
            ack = msg
        else:
            requests.append(msg.seq)
            if msg.seq < 1 and requests.count(msg.seq) == 1:
                send_item(gcs, new[msg.seq])  # item 1 never comes
    assert ack is not None and ack.type == MissionResult.OPERATION_CANCELLED
    assert requests.count(1) >= 3, f"the stub should re-request the missing item: {requests}"
    assert list(stub.missions.items) == old


def test_out_of_order_item_is_refused_and_keeps_old_mission(rig: tuple[AutopilotStub, GroundPeer]) -> None:
    stub, gcs = rig
    old = short_mission(stub.scenario)
    assert upload(gcs, old).type == MissionResult.ACCEPTED
    new = short_mission(stub.scenario)
    gcs.drain()
    gcs.mav.mission_count_send(1, 1, len(new), 0)
    assert gcs.wait_for("MISSION_REQUEST_INT", 2.0).seq == 0
    send_item(gcs, new[2])  # skips 0 and 1
    assert gcs.wait_for("MISSION_ACK", 2.0).type == MissionResult.INVALID_SEQUENCE
    assert gcs.wait_for("MISSION_REQUEST_INT", 2.0).seq == 0, "the stub asks for the expected item again"
    assert list(stub.missions.items) == old


@pytest.mark.parametrize(("bad", "result"), [
    (MissionItem(2, 31999, frame=MavFrame.MISSION), MissionResult.UNSUPPORTED),
    (MissionItem(2, MavCmd.NAV_WAYPOINT, frame=10, x=473977420, y=85455940, z=50.0), MissionResult.UNSUPPORTED_FRAME),
])
def test_unsupported_item_is_refused_and_keeps_old_mission(rig: tuple[AutopilotStub, GroundPeer], bad: MissionItem,
                                                           result: MissionResult) -> None:
    stub, gcs = rig
    old = short_mission(stub.scenario)
    assert upload(gcs, old).type == MissionResult.ACCEPTED
    new = short_mission(stub.scenario)
    new[2] = bad
    ack = upload(gcs, new)
    assert ack is not None and ack.type == result
    assert list(stub.missions.items) == old


def test_too_many_items_and_a_second_uploader(rig: tuple[AutopilotStub, GroundPeer]) -> None:
    stub, gcs = rig
    gcs.mav.mission_count_send(1, 1, stub.scenario.autopilot.mission_max_items + 1, 0)
    assert gcs.wait_for("MISSION_ACK", 2.0).type == MissionResult.NO_SPACE
    gcs.mav.mission_count_send(1, 1, 4, 0)
    assert gcs.wait_for("MISSION_REQUEST_INT", 2.0) is not None
    other = GroundPeer(stub.url.port)
    try:
        other.mav.srcSystem = 254
        other.mav.mission_count_send(1, 1, 2, 0)
        assert other.wait_for("MISSION_ACK", 2.0, lambda m: m.target_system == 254).type == MissionResult.DENIED
    finally:
        other.close()


def test_fly_short_mission_reports_progress_and_clear(rig: tuple[AutopilotStub, GroundPeer]) -> None:
    stub, gcs = rig
    items = short_mission(stub.scenario)
    assert upload(gcs, items).type == MissionResult.ACCEPTED
    assert gcs.command(400, 1.0).result == 0  # arm
    assert gcs.command(300, 0.0, 0.0).result == 0  # MAV_CMD_MISSION_START
    msgs = collect(gcs, 20.0)
    reached = [m.seq for _, m in msgs if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == [1, 2, 3], "ArduPilot flavour: item 0 is home, items 1.. are flown"
    currents = [m for _, m in msgs if m.get_type() == "MISSION_CURRENT"]
    assert [c.seq for c in currents][:1] == [1] and currents[-1].total == len(items)
    assert currents[-1].mission_state == 5  # MISSION_STATE_COMPLETE
    beats = [m for _, m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1]
    assert any(b.custom_mode == 3 for b in beats), "Copter AUTO while flying the mission"
    end = stub.trajectory.state_at(stub.sim_time_now())
    assert (end.pos_ned_m[0], end.pos_ned_m[1]) == pytest.approx((12.0, 12.0), abs=1.0)
    assert end.alt_rel_home_m == pytest.approx(88.0, abs=1.0)
    gcs.mav.mission_clear_all_send(1, 1, 0)
    assert gcs.wait_for("MISSION_ACK", 2.0).type == MissionResult.ACCEPTED
    assert stub.missions.items == ()
    assert gcs.command(300).result != 0, "no mission: MISSION_START refused"


@pytest.mark.slow
def test_px4_flies_from_item_0_on_auto_mission_mode(free_udp_port: Any) -> None:
    sc = plan_scenario("px4_plane.toml")
    with UdpHub("127.0.0.1", free_udp_port()) as hub, \
            AutopilotStub(sc, port=hub.port, seed=1, hold_until_mission=True) as stub:
        gcs = GroundPeer(hub.port)
        try:
            alt = sc.mission.start_alt_agl_m or 30.0
            items = [MissionItem(0, MavCmd.NAV_TAKEOFF, z=alt), waypoint(sc, 1, 20, 0, alt)]
            assert upload(gcs, items).type == MissionResult.ACCEPTED
            assert gcs.command(400, 1.0).result == 0
            # MAV_CMD_DO_SET_MODE: custom, main mode AUTO (4), sub mode MISSION (4)
            assert gcs.command(176, 1.0, 4.0, 4.0).result == 0
            msgs = collect(gcs, 20.0)
            assert [m.seq for _, m in msgs if m.get_type() == "MISSION_ITEM_REACHED"][:2] == [0, 1]
            assert stub.missions.mode == "auto"
        finally:
            gcs.close()
