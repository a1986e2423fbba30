"""Shared builders for the geolocation tests."""

from __future__ import annotations

import pymap3d

from payload_app.geo.frames import quat_from_euler_deg
from payload_app.types import VehicleState

LAT0, LON0, HOME_AMSL = 47.3977, 8.5456, 488.0


def state_at(
    north_m: float = 0.0,
    east_m: float = 0.0,
    agl_m: float = 100.0,
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0),
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
    t_boot_ms: float = 1000.0,
    **kwargs: object,
) -> VehicleState:
    """A vehicle state at local NED (north, east, -agl) about (LAT0, LON0, HOME_AMSL)."""
    lat, lon, h = pymap3d.ned2geodetic(north_m, east_m, -agl_m, LAT0, LON0, HOME_AMSL)
    return VehicleState(
        t_boot_ms=t_boot_ms,
        lat_deg=float(lat),
        lon_deg=float(lon),
        alt_amsl_m=float(h),
        alt_rel_home_m=float(h) - HOME_AMSL,
        vel_ned_m_s=vel_ned_m_s,
        q_ned_frd=tuple(float(x) for x in quat_from_euler_deg(*rpy_deg)),  # type: ignore[arg-type]
        home_alt_amsl_m=HOME_AMSL,
        **kwargs,  # type: ignore[arg-type]
    )


def euler_q(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    q = quat_from_euler_deg(roll, pitch, yaw)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))

