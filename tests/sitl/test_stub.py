"""The autopilot stub through the hub: real UDP on 127.0.0.1, real pymavlink on both ends."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sitl.autopilot.mavlink_common import mavlink
from sitl.autopilot.stub import AutopilotStub
from sitl.autopilot.truth_log import read_truth_jsonl
from sitl.hub import UdpHub
from sitl.scenario import Scenario, load_scenario, scenario_from_mapping
from tests.sitl.ground import GroundPeer

DEMO = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "demo.toml"
ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
GPI = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT


@pytest.fixture(scope="module")
def demo() -> Scenario:
    return load_scenario(DEMO)


@pytest.fixture
def hub(free_udp_port: Callable[[], int]) -> Iterator[UdpHub]:
    with UdpHub("127.0.0.1", free_udp_port()) as h:
        yield h


@pytest.fixture
def stub(hub: UdpHub, demo: Scenario) -> Iterator[AutopilotStub]:
    with AutopilotStub(demo, port=hub.port, seed=1) as s:
        yield s


@pytest.fixture
def gcs(hub: UdpHub, stub: AutopilotStub) -> Iterator[GroundPeer]:
    peer = GroundPeer(hub.port)
    peer.wait_for("HEARTBEAT", 2.0)
    yield peer
    peer.close()


def test_streams_heartbeat_attitude_and_position_at_their_rates(gcs: GroundPeer) -> None:
    gcs.drain()
    counts = gcs.count(2.0)
    assert 85 <= counts["ATTITUDE"] <= 105, counts
    assert 85 <= counts["ATTITUDE_QUATERNION"] <= 105, counts
    assert 17 <= counts["GLOBAL_POSITION_INT"] <= 22, counts
    assert 1 <= counts["HEARTBEAT"] <= 3, counts
    assert 1 <= counts["SYSTEM_TIME"] <= 3, counts
    hb = gcs.wait_for("HEARTBEAT", 1.5)
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # the demo starts airborne


def test_boot_clock_is_offset_and_sent_values_match_truth(gcs: GroundPeer, stub: AutopilotStub) -> None:
    att = gcs.wait_for("ATTITUDE_QUATERNION")
    boot_at_arrival = stub.boot_ms_now()
    assert 123456 <= att.time_boot_ms <= boot_at_arrival  # clock starts at the scenario's offset
    assert boot_at_arrival - att.time_boot_ms < 100  # 5 ms latency + 2 ms jitter + scheduling
    truth = stub.trajectory.state_at(stub.sim_time_from_boot_ms(att.time_boot_ms))
    sent = Rotation.from_quat([att.q1, att.q2, att.q3, att.q4], scalar_first=True)
    error_deg = np.degrees((sent.inv() * Rotation.from_quat(truth.q_ned_frd, scalar_first=True)).magnitude())
    assert error_deg < 0.5  # demo noise is 0.05 deg per axis
    pos = gcs.wait_for("GLOBAL_POSITION_INT")
    truth = stub.trajectory.state_at(stub.sim_time_from_boot_ms(pos.time_boot_ms))
    assert pos.lat / 1e7 == pytest.approx(truth.lat_deg, abs=2e-7)
    assert pos.lon / 1e7 == pytest.approx(truth.lon_deg, abs=2e-7)
    assert pos.relative_alt / 1000 == pytest.approx(truth.alt_rel_home_m, abs=0.3)
    assert pos.alt / 1000 == pytest.approx(truth.alt_amsl_m, abs=0.3)
    sys_time = gcs.wait_for("SYSTEM_TIME")
    assert abs(sys_time.time_unix_usec / 1e6 - time.time()) < 2.0


def test_set_message_interval_changes_the_stream(gcs: GroundPeer) -> None:
    ack = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, GPI, 40_000)  # 25 Hz
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    ack = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, ATTITUDE, -1)  # off
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    gcs.drain()
    counts = gcs.count(1.0)
    assert 21 <= counts["GLOBAL_POSITION_INT"] <= 27, counts
    assert counts["ATTITUDE"] == 0, counts
    assert counts["ATTITUDE_QUATERNION"] >= 40, counts
    ack = gcs.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, GPI)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.wait_for("MESSAGE_INTERVAL", 1.0, lambda m: m.message_id == GPI).interval_us == 40_000
    ack = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, 100_000)
    assert ack.result == mavlink.MAV_RESULT_DENIED  # not a message this stub streams


def test_timesync_is_answered_with_the_boot_clock(gcs: GroundPeer, stub: AutopilotStub) -> None:
    gcs.mav.timesync_send(0, 987654321)
    sent_boot_ms = stub.boot_ms_now()
    reply = gcs.wait_for("TIMESYNC", 1.0, lambda m: m.ts1 == 987654321)
    assert reply is not None
    assert reply.tc1 / 1e6 == pytest.approx(sent_boot_ms, abs=50.0)


def test_latency_delays_answers_and_telemetry(gcs: GroundPeer, stub: AutopilotStub) -> None:
    stub.set_latency(120.0, jitter_ms=0.0)
    gcs.drain()
    time.sleep(0.2)
    gcs.drain()
    start = time.monotonic()
    gcs.mav.timesync_send(0, 42)
    assert gcs.wait_for("TIMESYNC", 1.0, lambda m: m.ts1 == 42) is not None
    assert time.monotonic() - start >= 0.115
    att = gcs.wait_for("ATTITUDE")
    assert stub.boot_ms_now() - att.time_boot_ms >= 115.0


def test_commands_are_acknowledged(gcs: GroundPeer, demo: Scenario) -> None:
    ack = gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert ack.target_system == 255
    home = gcs.wait_for("HOME_POSITION")
    assert home.latitude == round(demo.origin.lat_deg * 1e7)
    assert home.altitude == round(demo.origin.alt_amsl_m * 1000)
    ack = gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    version = gcs.wait_for("AUTOPILOT_VERSION")
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert gcs.command(mavlink.MAV_CMD_USER_1).result == mavlink.MAV_RESULT_UNSUPPORTED
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999).result == mavlink.MAV_RESULT_DENIED
    assert gcs.command(mavlink.MAV_CMD_USER_1, target_system=7) is None  # not for this vehicle


def test_parameter_protocol(gcs: GroundPeer, stub: AutopilotStub) -> None:
    gcs.mav.param_request_list_send(1, 1)
    values = [m for _, m in gcs.collect(0.5) if m.get_type() == "PARAM_VALUE"]
    table = stub.params
    assert {v.param_id for v in values} == set(table)
    assert all(v.param_type == mavlink.MAV_PARAM_TYPE_REAL32 and v.param_count == len(table) for v in values)
    gcs.mav.param_request_read_send(1, 1, b"RTL_ALT", -1)
    assert gcs.wait_for("PARAM_VALUE", 1.0, lambda m: m.param_id == "RTL_ALT").param_value == 10000.0
    gcs.mav.param_request_read_send(1, 1, b"", 0)
    assert gcs.wait_for("PARAM_VALUE", 1.0).param_index == 0
    gcs.mav.param_set_send(1, 1, b"WPNAV_SPEED", 750.0, mavlink.MAV_PARAM_TYPE_REAL32)
    echo = gcs.wait_for("PARAM_VALUE", 1.0, lambda m: m.param_id == "WPNAV_SPEED")
    assert echo.param_value == 750.0
    assert stub.params["WPNAV_SPEED"] == 750.0
    gcs.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert gcs.wait_for("PARAM_VALUE", 0.4, lambda m: m.param_id == "NO_SUCH_PARAM") is None
    assert "NO_SUCH_PARAM" not in stub.params


def test_link_drop_silences_the_stub(gcs: GroundPeer, stub: AutopilotStub) -> None:
    stub.drop_link(0.8)
    time.sleep(0.02)  # let packets already on the wire arrive
    gcs.drain()
    gcs.mav.timesync_send(0, 7)
    silent = gcs.collect(0.6)
    assert silent == [], f"{len(silent)} messages during the drop"
    assert not stub.link_up
    time.sleep(0.3)
    assert stub.link_up
    assert gcs.count(0.5)["ATTITUDE"] >= 15


def test_reboot_resets_time_boot_ms(gcs: GroundPeer, stub: AutopilotStub) -> None:
    before = gcs.wait_for("ATTITUDE").time_boot_ms
    assert before >= 123456
    gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, ATTITUDE, 200_000)
    stub.reboot(silence_s=0.3)
    assert stub.boot_ms_now() < 100
    after = gcs.wait_for("ATTITUDE", 1.5, lambda m: m.time_boot_ms < before)
    assert after is not None and 250 <= after.time_boot_ms < 1500
    assert stub.status().reboots == 1
    gcs.drain()
    assert gcs.count(0.5)["ATTITUDE"] >= 12  # back to the default 50 Hz (5 Hz would give ~3)


def test_loss_drops_a_fraction(gcs: GroundPeer, stub: AutopilotStub) -> None:
    stub.set_loss(0.5)
    gcs.drain()
    n = gcs.count(1.0)["ATTITUDE"]
    assert 12 <= n <= 38, n  # 25 expected of 50


def test_bad_fault_arguments_are_named(stub: AutopilotStub) -> None:
    with pytest.raises(ValueError, match="seconds=-1"):
        stub.drop_link(-1)
    with pytest.raises(ValueError, match="latency_ms=-5"):
        stub.set_latency(-5)
    with pytest.raises(ValueError, match=r"jitter_ms=nan"):
        stub.set_latency(5, float("nan"))
    with pytest.raises(ValueError, match=r"fraction=1\.0"):
        stub.set_loss(1.0)
    with pytest.raises(ValueError, match="silence_s=inf"):
        stub.reboot(float("inf"))


def test_bad_url_and_clock_before_start(demo: Scenario) -> None:
    with pytest.raises(ValueError, match=r"connection url 'tcp:1\.2\.3\.4:5'"):
        AutopilotStub(demo, url="tcp:1.2.3.4:5")
    with pytest.raises(RuntimeError, match="before start"):
        AutopilotStub(demo, url="udpout:127.0.0.1:14550").boot_ms_now()


def test_scenario_faults_and_truth_file(hub: UdpHub, tmp_path: Path) -> None:
    scenario = scenario_from_mapping(
        {
            "autopilot": {"boot_offset_ms": 5000.0, "reboot_boot_ms": 10.0},
            "faults": {"link_drop_at_s": 0.4, "link_drop_s": 0.5, "reboot_at_s": 1.2, "reboot_silence_s": 0.2},
        }
    )
    path = tmp_path / "truth.jsonl"
    with AutopilotStub(scenario, url=f"udpout:127.0.0.1:{hub.port}", seed=2, truth_path=path) as stub:
        gcs = GroundPeer(hub.port)
        received = gcs.collect(1.8)
        gcs.close()
        truth = stub.truth
    boot = np.array([m.time_boot_ms for _, m in received if m.get_type() == "ATTITUDE"])
    arrival = np.array([t for t, m in received if m.get_type() == "ATTITUDE"])
    gaps = np.diff(arrival)
    assert gaps.max() >= 0.45  # the link drop
    assert boot[0] >= 5000 and boot[-1] < 1000  # the reboot restarted the clock
    assert stub.status().reboots == 1
    on_disk = read_truth_jsonl(path)
    assert len(on_disk) == len(truth) >= 80  # 50 Hz for ~1.8 s
    sample = on_disk[len(on_disk) // 2]
    state = stub.trajectory.state_at(sample.t_s)
    assert sample.lat_deg == state.lat_deg and sample.q_ned_frd == state.q_ned_frd


def test_udpin_answers_the_last_sender(free_udp_port: Callable[[], int], demo: Scenario) -> None:
    port = free_udp_port()
    with AutopilotStub(demo, url=f"udpin://127.0.0.1:{port}", seed=1) as stub:
        ground = GroundPeer(port)  # udpout straight to the stub, no hub
        ground.mav.timesync_send(0, 555)
        reply = ground.wait_for("TIMESYNC", 1.0, lambda m: m.ts1 == 555)
        assert reply is not None
        assert ground.wait_for("ATTITUDE", 1.0) is not None
        ground.close()
        assert stub.status().rx_messages >= 2


def test_garbage_and_command_int_are_handled(gcs: GroundPeer, stub: AutopilotStub, hub: UdpHub) -> None:
    rng = np.random.default_rng(0)
    junk = gcs.conn.port  # the ground peer's own socket, so the hub forwards the junk to the stub
    for _ in range(20):
        junk.sendto(rng.integers(0, 256, 64, dtype=np.uint8).tobytes(), ("127.0.0.1", hub.port))
    junk.sendto(b"\xfd\x09\x00\x00\x00\xff\xbe\x6f\x00\x00", ("127.0.0.1", hub.port))  # truncated MAVLink 2
    gcs.mav.command_int_send(1, 1, 0, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 0,
                             mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 0, 0, 0, 0, 0, 0)  # fmt: skip
    ack = gcs.wait_for("COMMAND_ACK", 1.5, lambda m: m.command == mavlink.MAV_CMD_REQUEST_MESSAGE)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.wait_for("SYSTEM_TIME", 1.5) is not None
    gcs.drain()
    assert gcs.count(0.5)["ATTITUDE"] >= 15  # still flying
