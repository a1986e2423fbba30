"""MAVLink encoders of the stub: state (errors added by :mod:`sitl.autopilot.errors`) -> pymavlink ``*_send``.

``mav`` is a pymavlink ``MAVLink`` encoder of the ``common`` dialect; ``t_boot_ms`` is the
autopilot's boot clock.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from sitl.autopilot.mavlink_common import mavlink
from sitl.autopilot.trajectory import TrueState
from sitl.scenario import AutopilotSettings, OriginSettings

UINT32 = 2**32
FIRMWARE_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | 255  # 4.5.7 official
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
)


def _boot_ms(t_boot_ms: float) -> int:
    return int(t_boot_ms) % UINT32


def custom_mode(settings: AutopilotSettings, flying: bool) -> int:
    """AUTO while flying, else the manual/stabilize mode, in the firmware's own encoding."""
    if settings.firmware == "px4":  # main mode in bits 16-23, sub mode in 24-31
        return (4 << 16) | (4 << 24) if flying else (1 << 16)  # AUTO.MISSION / MANUAL
    if settings.vehicle_type == "fixed_wing":
        return 10 if flying else 0  # Plane AUTO / MANUAL
    return 3 if flying else 0  # Copter AUTO / STABILIZE


def send_heartbeat(mav: mavlink.MAVLink, settings: AutopilotSettings, armed: bool, flying: bool,
                   mode: int | None = None) -> None:
    """``mode``: the custom mode to report (None: AUTO while flying, else manual)."""
    vehicle = mavlink.MAV_TYPE_QUADROTOR if settings.vehicle_type == "quadrotor" else mavlink.MAV_TYPE_FIXED_WING
    firmware = mavlink.MAV_AUTOPILOT_PX4 if settings.firmware == "px4" else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    auto = flying if mode is None else mode in (custom_mode(settings, True),)
    if auto:
        base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    status = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
    mav.heartbeat_send(vehicle, firmware, base, custom_mode(settings, flying) if mode is None else mode, status)


def send_attitude(mav: mavlink.MAVLink, t_boot_ms: float, rot: Rotation, rates_frd_rad_s: tuple[float, ...]) -> None:
    yaw, pitch, roll = rot.as_euler("ZYX")
    mav.attitude_send(_boot_ms(t_boot_ms), roll, pitch, yaw, *rates_frd_rad_s)


def send_attitude_quaternion(
    mav: mavlink.MAVLink, t_boot_ms: float, rot: Rotation, rates_frd_rad_s: tuple[float, ...]
) -> None:
    w, x, y, z = rot.as_quat(canonical=True, scalar_first=True)
    mav.attitude_quaternion_send(_boot_ms(t_boot_ms), w, x, y, z, *rates_frd_rad_s)


def send_global_position_int(
    mav: mavlink.MAVLink,
    t_boot_ms: float,
    measured: tuple[float, float, float, float],
    state: TrueState,
) -> None:
    """``measured`` is (lat_deg, lon_deg, alt_amsl_m, alt_rel_home_m); velocity and heading from ``state``."""
    lat, lon, alt_amsl, alt_rel = measured
    vn, ve, vd = state.vel_ned_m_s
    heading_cdeg = round(np.degrees(state.roll_pitch_yaw_rad[2]) * 100.0) % 36000
    mav.global_position_int_send(
        _boot_ms(t_boot_ms),
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt_amsl * 1000.0),
        round(alt_rel * 1000.0),
        round(vn * 100.0),
        round(ve * 100.0),
        round(vd * 100.0),
        heading_cdeg,
    )


def send_system_time(mav: mavlink.MAVLink, t_boot_ms: float, time_unix_usec: int) -> None:
    mav.system_time_send(time_unix_usec, _boot_ms(t_boot_ms))


def send_home_position(mav: mavlink.MAVLink, origin: OriginSettings, time_usec: int) -> None:
    mav.home_position_send(
        round(origin.lat_deg * 1e7),
        round(origin.lon_deg * 1e7),
        round(origin.alt_amsl_m * 1000.0),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        time_usec,
    )


def send_autopilot_version(mav: mavlink.MAVLink, settings: AutopilotSettings) -> None:
    mav.autopilot_version_send(
        CAPABILITIES,
        FIRMWARE_VERSION,
        0,
        0,
        0,
        [0] * 8,
        [0] * 8,
        [0] * 8,
        0,
        0,
        0x5349_544C_0000_0000 | settings.system_id,  # ASCII "SITL", then the system id
    )
