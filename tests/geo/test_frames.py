"""Frames: Euler/quaternion conventions against hand-written rotation matrices, geodetic round trip."""

from __future__ import annotations

import numpy as np
import pytest

from payload_app.geo.frames import (
    R_FRD_FROM_OPTICAL,
    GeoOrigin,
    euler_deg_from_quat,
    geodetic_to_ned,
    ned_to_geodetic,
    quat_from_euler_deg,
    rotation_from_quat,
)


def euler_matrix(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """Independent aerospace body->NED matrix, written out element by element."""
    r, p, y = np.radians([roll_deg, pitch_deg, yaw_deg])
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
            [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
            [-sp, sr * cp, cr * cp],
        ]
    )


@pytest.mark.parametrize("rpy", [(0, 0, 0), (10, -20, 30), (-5, 3, 179.5), (3, 2, -179.5), (45, 60, -90)])
def test_quat_from_euler_matches_hand_written_matrix(rpy: tuple[float, float, float]) -> None:
    q = quat_from_euler_deg(*rpy)
    assert q.shape == (4,) and q[0] >= 0
    np.testing.assert_allclose(rotation_from_quat(q).as_matrix(), euler_matrix(*rpy), atol=1e-12)
    np.testing.assert_allclose(euler_deg_from_quat(q), rpy, atol=1e-9)


def test_scalar_first_convention() -> None:
    # 90 deg yaw: w = x = cos(45), rotation about down; body forward -> east.
    q = quat_from_euler_deg(0, 0, 90)
    np.testing.assert_allclose(q, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(rotation_from_quat(q).apply([1, 0, 0]), [0, 1, 0], atol=1e-12)


def test_optical_axes_map_to_frd() -> None:
    np.testing.assert_array_equal(R_FRD_FROM_OPTICAL @ [0, 0, 1], [1, 0, 0])  # z forward
    np.testing.assert_array_equal(R_FRD_FROM_OPTICAL @ [1, 0, 0], [0, 1, 0])  # x right
    np.testing.assert_array_equal(R_FRD_FROM_OPTICAL @ [0, 1, 0], [0, 0, 1])  # y down
    assert np.isclose(np.linalg.det(R_FRD_FROM_OPTICAL), 1.0)


@pytest.mark.parametrize("bad", [(0, 0, 0, 0), (1, 0, 0), (np.nan, 0, 0, 1)])
def test_bad_quaternion_is_rejected_with_its_name(bad: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="q_ned_frd"):
        rotation_from_quat(bad, "q_ned_frd")


def test_geodetic_round_trip_keeps_amsl_heights() -> None:
    origin = GeoOrigin(47.397742, 8.545594, 488.0, geoid_height_m=47.4)
    ned = np.array([[100.0, -250.0, 12.0], [0.0, 0.0, 0.0], [-1500.0, 800.0, -30.0]])
    lat, lon, alt = ned_to_geodetic(ned, origin)
    assert np.isclose(alt[1], 488.0) and np.isclose(lat[1], origin.lat_deg)
    # Down 12 m is (nearly) 12 m lower AMSL at 270 m distance (earth curvature ~ 6 mm).
    assert abs(alt[0] - (488.0 - 12.0)) < 0.01
    # 100 m north is about 100 / 111_200 deg of latitude.
    assert abs((lat[0] - origin.lat_deg) * 111_200 - 100.0) < 0.5
    np.testing.assert_allclose(geodetic_to_ned(lat, lon, alt, origin), ned, atol=1e-6)


def test_geo_origin_rejects_bad_latitude() -> None:
    with pytest.raises(ValueError, match=r"lat_deg = 91"):
        GeoOrigin(91.0, 0.0, 0.0)
