"""TelemetryHistory.state_at against a known trajectory; refusal, staleness, reboot, gimbal frames."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings, TelemetrySettings
from payload_app.mavlink.telemetry import TelemetryHistory, TelemetryUnavailable, gimbal_yaw_is_earth_frame
from tests.mavlink import trajectory as traj
from tests.mavlink.peers import FakeAutopilot, UdpPeer, mavcommon, wait_for


def _history(att_rate_hz: float, use_quaternion: bool, **kw: float) -> TelemetryHistory:
    rng = np.random.default_rng(0)
    hist = TelemetryHistory(TelemetrySettings(**kw))
    make_att = traj.attitude_quaternion if use_quaternion else traj.attitude
    for t_ms in traj.sample_times_ms(att_rate_hz, 30.0, 2.0, rng):
        hist.add(make_att(t_ms))
    for t_ms in traj.sample_times_ms(10.0, 30.0, 3.0, rng):
        hist.add(traj.global_position_int(t_ms))
    return hist


def _errors(hist: TelemetryHistory, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    att_err, pos_err = [], []
    for t in times_s:
        st = hist.state_at(t * 1000.0)
        est = Rotation.from_quat(st.q_ned_frd, scalar_first=True)
        att_err.append(np.degrees((traj.rotation(t).inv() * est).magnitude()))
        pos_err.append(traj.position_error_m(st.lat_deg, st.lon_deg, st.alt_amsl_m, t))
    return np.array(att_err), np.array(pos_err)


@pytest.mark.parametrize(("rate_hz", "quaternion"), [(50.0, True), (10.0, False)])
def test_state_at_follows_known_trajectory_through_yaw_wrap(rate_hz: float, quaternion: bool) -> None:
    hist = _history(rate_hz, quaternion)
    rng = np.random.default_rng(1)
    times = rng.uniform(1.0, 29.0, 400)
    # Include instants right at the +-180 deg yaw crossings.
    grid = np.arange(1.0, 29.0, 0.001)
    yaw_wraps = [t for t in grid if abs(abs(traj.rotation(t).as_euler("ZYX")[0]) - math.pi) < 2e-3]
    assert yaw_wraps, "trajectory must cross +-180 deg yaw"
    times = np.concatenate([times, yaw_wraps])
    att_err, pos_err = _errors(hist, times)
    assert np.percentile(att_err, 95) < 0.1, np.percentile(att_err, 95)
    assert pos_err.max() < 0.2, pos_err.max()
    st = hist.state_at(15_000.0)
    assert st.vel_ned_m_s == pytest.approx(traj.vel_ned_m_s(15.0), abs=0.1)
    assert not st.stale and 0.0 <= st.age_ms < 110.0


def test_refuses_to_extrapolate_beyond_the_bound() -> None:
    hist = _history(50.0, True, max_extrapolation_ms=100.0, history_s=10.0)
    st = hist.state_at(29_950.0)  # just past the last samples: dead-reckoned
    assert traj.position_error_m(st.lat_deg, st.lon_deg, st.alt_amsl_m, 29.95) < 0.2
    with pytest.raises(TelemetryUnavailable, match="after the newest sample"):
        hist.state_at(30_300.0)
    with pytest.raises(TelemetryUnavailable, match="before the oldest sample"):
        hist.state_at(5_000.0)  # trimmed: history_s=10


def test_no_data_and_bad_time_are_clear_errors() -> None:
    hist = TelemetryHistory(TelemetrySettings())
    with pytest.raises(TelemetryUnavailable, match="no ATTITUDE_QUATERNION received; no ATTITUDE received"):
        hist.state_at(1000.0)
    hist.add(traj.attitude_quaternion(1000))
    with pytest.raises(TelemetryUnavailable, match="no GLOBAL_POSITION_INT received"):
        hist.state_at(1000.0)
    with pytest.raises(ValueError, match="finite"):
        hist.state_at(float("nan"))


def test_stale_flag_over_a_gap() -> None:
    hist = TelemetryHistory(TelemetrySettings(stale_after_ms=500.0))
    for t_ms in (1000, 3000):
        hist.add(traj.attitude_quaternion(t_ms))
        hist.add(traj.global_position_int(t_ms))
    st = hist.state_at(2000.0)
    assert st.stale and st.age_ms == pytest.approx(1000.0)
    assert not hist.state_at(1100.0).stale


def test_reboot_clears_history() -> None:
    hist = _history(50.0, True)
    assert hist.state_at(20_000.0)
    hist.add(traj.attitude_quaternion(200))  # time_boot_ms went back: autopilot rebooted
    stats = hist.stats()
    assert stats.reboots == 1 and stats.samples["GLOBAL_POSITION_INT"] == 0
    with pytest.raises(TelemetryUnavailable):
        hist.state_at(20_000.0)


def test_out_of_order_sample_is_dropped_not_a_reboot() -> None:
    hist = TelemetryHistory(TelemetrySettings())
    hist.add(traj.attitude_quaternion(1000))
    hist.add(traj.attitude_quaternion(980))
    assert hist.stats().out_of_order == 1 and hist.stats().reboots == 0


def _gimbal_msg(t_ms: int, q_wxyz: np.ndarray, flags: int) -> object:
    return traj.roundtrip(
        mavcommon.MAVLink_gimbal_device_attitude_status_message(0, 0, t_ms, flags, list(q_wxyz), 0, 0, 0, 0)
    )


def test_gimbal_vehicle_frame_and_earth_frame() -> None:
    hist = _history(50.0, True)
    # Camera pitched 90 deg down, yaw 0 relative to the vehicle's heading.
    q_vehicle = Rotation.from_euler("ZYX", [0.0, -math.pi / 2, 0.0]).as_quat(scalar_first=True)
    for t_ms in range(0, 30_000, 50):
        hist.add(_gimbal_msg(t_ms, q_vehicle, mavcommon.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME))
    st = hist.state_at(12_345.0)
    assert st.gimbal_q_ned_cam is not None
    cam = Rotation.from_quat(st.gimbal_q_ned_cam, scalar_first=True)
    yaw_vehicle = traj.rotation(12.345).as_euler("ZYX")[0]
    expected = Rotation.from_euler("ZYX", [yaw_vehicle, -math.pi / 2, 0.0])
    assert np.degrees((expected.inv() * cam).magnitude()) < 0.1
    hist2 = _history(50.0, True)
    q_earth = Rotation.from_euler("ZYX", [math.radians(30), -0.5, 0.0]).as_quat(scalar_first=True)
    for t_ms in range(0, 30_000, 50):
        hist2.add(_gimbal_msg(t_ms, q_earth, mavcommon.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME))
    cam2 = Rotation.from_quat(hist2.state_at(12_345.0).gimbal_q_ned_cam, scalar_first=True)
    assert np.degrees((Rotation.from_quat(q_earth, scalar_first=True).inv() * cam2).magnitude()) < 0.01


def test_gimbal_flag_rules() -> None:
    assert gimbal_yaw_is_earth_frame(64)
    assert not gimbal_yaw_is_earth_frame(32)
    assert gimbal_yaw_is_earth_frame(16)  # legacy yaw lock
    assert not gimbal_yaw_is_earth_frame(16 | 32)
    assert not gimbal_yaw_is_earth_frame(0)


def test_range_and_home() -> None:
    hist = _history(50.0, True)
    for t_ms, cm in ((10_000, 3000), (10_100, 3100)):
        hist.add(traj.roundtrip(mavcommon.MAVLink_distance_sensor_message(t_ms, 20, 4000, cm, 0, 0, 25, 0)))
    hist.add(traj.roundtrip(mavcommon.MAVLink_distance_sensor_message(10_050, 20, 4000, 999, 0, 0, 0, 0)))  # forward
    home = mavcommon.MAVLink_home_position_message(473977000, 85456000, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
    hist.add(traj.roundtrip(home))
    st = hist.state_at(10_050.0)
    assert st.range_to_ground_m == pytest.approx(30.5)
    assert st.home_alt_amsl_m == pytest.approx(488.0)
    assert hist.state_at(20_000.0).range_to_ground_m is None


def test_attached_to_link_takes_only_the_autopilot() -> None:
    async def main() -> None:
        ap = await FakeAutopilot(sysid=1).start()
        try:
            settings = LinkSettings(url=f"udpout:127.0.0.1:{ap.port}", heartbeat_hz=10.0, message_rates_hz={})
            async with MavlinkLink(settings) as link:
                hist = TelemetryHistory(TelemetrySettings()).attach(link)
                assert await link.wait_autopilot(2.0)
                intruder = UdpPeer(2, 1, remote=ap.remote)
                intruder.transport = ap.transport
                for t_ms in range(1000, 2001, 100):
                    ap.send(traj.attitude_quaternion(t_ms))
                    ap.send(traj.global_position_int(t_ms))
                    intruder.send(traj.attitude_quaternion(t_ms + 50))
                assert await wait_for(lambda: hist.stats().samples["GLOBAL_POSITION_INT"] == 11, 2.0)
                assert hist.stats().samples["ATTITUDE_QUATERNION"] == 11
                st = hist.state_at(1550.0)
                assert traj.position_error_m(st.lat_deg, st.lon_deg, st.alt_amsl_m, 1.55) < 0.2
                # the intruder's datagrams may still be on their way (one CI run had 10 of 11 here)
                assert await wait_for(lambda: link.health().other_system_rx >= 11, 2.0), link.health()
                hist.detach()
        finally:
            ap.close()

    asyncio.run(main())


def test_gimbal_status_addressed_to_the_autopilot_is_still_taken() -> None:
    async def main() -> None:
        ap = await FakeAutopilot(sysid=1).start()
        try:
            settings = LinkSettings(url=f"udpout:127.0.0.1:{ap.port}", heartbeat_hz=10.0, message_rates_hz={})
            async with MavlinkLink(settings) as link:
                hist = TelemetryHistory(TelemetrySettings()).attach(link)
                assert await link.wait_autopilot(2.0)
                gimbal = UdpPeer(1, 154, remote=ap.remote)  # MAV_COMP_ID_GIMBAL of the same vehicle
                gimbal.transport = ap.transport
                foreign = UdpPeer(2, 154, remote=ap.remote)
                foreign.transport = ap.transport
                flags = mavcommon.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME
                status = mavcommon.MAVLink_gimbal_device_attitude_status_message
                for t_ms in (1000, 1050):
                    gimbal.send(status(1, 1, t_ms, flags, [1, 0, 0, 0], 0, 0, 0, 0))
                    foreign.send(status(1, 1, t_ms + 10, flags, [1, 0, 0, 0], 0, 0, 0, 0))
                await wait_for(lambda: hist.stats().samples["GIMBAL_DEVICE_ATTITUDE_STATUS"] >= 2, 2.0)
                await asyncio.sleep(0.05)
                assert hist.stats().samples["GIMBAL_DEVICE_ATTITUDE_STATUS"] == 2
        finally:
            ap.close()

    asyncio.run(main())
