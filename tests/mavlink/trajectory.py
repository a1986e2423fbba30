"""A known synthetic flight for telemetry tests: a climbing circle (yaw sweeps through +-180 deg
twice in 30 s) with oscillating roll and pitch, and the MAVLink messages an autopilot would send
for it (real pymavlink encoding, so fields carry their wire quantisation)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pymap3d
from scipy.spatial.transform import Rotation

from tests.mavlink.peers import mavcommon

LAT0_DEG, LON0_DEG, ALT0_M = 47.3977, 8.5456, 488.0
RADIUS_M, OMEGA_RAD_S, CLIMB_M_S = 60.0, 0.25, 0.5


def ned_m(t_s: float) -> tuple[float, float, float]:
    a = OMEGA_RAD_S * t_s
    return RADIUS_M * math.sin(a), RADIUS_M * (1.0 - math.cos(a)), -CLIMB_M_S * t_s


def vel_ned_m_s(t_s: float) -> tuple[float, float, float]:
    a = OMEGA_RAD_S * t_s
    v = RADIUS_M * OMEGA_RAD_S
    return v * math.cos(a), v * math.sin(a), -CLIMB_M_S


def geodetic(t_s: float) -> tuple[float, float, float]:
    n, e, d = ned_m(t_s)
    lat, lon, alt = pymap3d.ned2geodetic(n, e, d, LAT0_DEG, LON0_DEG, ALT0_M)
    return float(lat), float(lon), float(alt)


def rotation(t_s: float) -> Rotation:
    """Body FRD -> NED: yaw = course + a wobble, coordinated-turn bank plus oscillation."""
    yaw = OMEGA_RAD_S * t_s + 0.1 * math.sin(0.9 * t_s)
    roll = math.atan(RADIUS_M * OMEGA_RAD_S**2 / 9.81) + math.radians(5.0) * math.sin(1.3 * t_s)
    pitch = math.radians(3.0) + math.radians(2.0) * math.sin(0.7 * t_s)
    return Rotation.from_euler("ZYX", [yaw, pitch, roll])


def body_rates(t_s: float, h: float = 1e-4) -> np.ndarray:
    return (rotation(t_s).inv() * rotation(t_s + h)).as_rotvec() / h


_MAV = mavcommon.MAVLink(None, 1, 1)


def roundtrip(msg: Any) -> Any:
    """Encode and decode with pymavlink (wire quantisation, a real decoded message object)."""
    buf = msg.pack(_MAV)
    _MAV.seq = (_MAV.seq + 1) % 256
    return _MAV.decode(bytearray(buf))


def attitude_quaternion(t_ms: int) -> Any:
    t = t_ms / 1000.0
    w, x, y, z = rotation(t).as_quat(scalar_first=True)
    p, q, r = body_rates(t)
    return roundtrip(mavcommon.MAVLink_attitude_quaternion_message(t_ms, w, x, y, z, p, q, r))


def attitude(t_ms: int) -> Any:
    t = t_ms / 1000.0
    yaw, pitch, roll = rotation(t).as_euler("ZYX")
    p, q, r = body_rates(t)
    return roundtrip(mavcommon.MAVLink_attitude_message(t_ms, roll, pitch, yaw, p, q, r))


def global_position_int(t_ms: int) -> Any:
    t = t_ms / 1000.0
    lat, lon, alt = geodetic(t)
    vn, ve, vd = vel_ned_m_s(t)
    rel = alt - ALT0_M + 30.0
    hdg = int(math.degrees(math.atan2(ve, vn)) % 360 * 100)
    return roundtrip(
        mavcommon.MAVLink_global_position_int_message(
            t_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), round(rel * 1000),
            round(vn * 100), round(ve * 100), round(vd * 100), hdg,
        )
    )


def sample_times_ms(rate_hz: float, duration_s: float, jitter_ms: float, rng: np.random.Generator) -> list[int]:
    """Integer ms stamps at ``rate_hz`` with uniform jitter, strictly increasing."""
    base = np.arange(0.0, duration_s * 1000.0, 1000.0 / rate_hz)
    stamps = np.round(base + rng.uniform(-jitter_ms, jitter_ms, base.size)).astype(int)
    return sorted(set(int(s) for s in stamps if s >= 0))


def position_error_m(lat: float, lon: float, alt: float, t_s: float) -> float:
    n, e, d = pymap3d.geodetic2ned(lat, lon, alt, *geodetic(t_s))
    return float(math.sqrt(n * n + e * e + d * d))
