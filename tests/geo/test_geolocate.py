"""Geolocator: golden positions, rejections with reasons, terrain, range sensor, gimbal."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pymap3d
import pytest

from payload_app.geo.frames import GeoOrigin
from payload_app.geo.geolocate import Geolocator, GeoRejected, GeoRejectReason
from payload_app.geo.settings import GeoSettings
from payload_app.geo.terrain import TerrainGrid
from payload_app.types import Detection
from tests.geo.helpers import HOME_AMSL, LAT0, LON0, euler_q, state_at

ORIGIN = GeoOrigin(LAT0, LON0, HOME_AMSL)


def locator(**overrides: object) -> Geolocator:
    settings = GeoSettings(**{"box_anchor": "bottom_centre", **overrides})  # type: ignore[arg-type]
    return Geolocator(settings, origin=ORIGIN)


def test_nadir_centre_is_below_the_vehicle_in_geodetic_terms() -> None:
    geo = locator()
    target = geo.locate_pixel((195.0, 150.0), state_at(30.0, -40.0, 100.0))
    np.testing.assert_allclose(target.pos_ned_m, (30.0, -40.0, 0.0), atol=1e-6)
    lat, lon, _ = pymap3d.ned2geodetic(30.0, -40.0, 0.0, LAT0, LON0, HOME_AMSL)
    assert abs(target.lat_deg - lat) < 1e-9 and abs(target.lon_deg - lon) < 1e-9
    assert target.alt_amsl_m == pytest.approx(HOME_AMSL)
    assert target.ground_range_m == pytest.approx(0.0, abs=1e-6)
    assert 0.5 < target.h_acc_m < 3.0 and target.v_acc_m == pytest.approx(10**0.5)  # flat plane: + 3 m relief


def test_oblique_mount_looks_ahead() -> None:
    geo = locator(mount_pitch_deg=-45.0)
    target = geo.locate_pixel((195.0, 150.0), state_at(agl_m=100.0, rpy_deg=(0, 0, 90)))
    np.testing.assert_allclose(target.pos_ned_m, (0.0, 100.0, 0.0), atol=1e-6)
    assert target.ground_range_m == pytest.approx(100.0)


def test_gimbal_attitude_from_state_overrides_mount() -> None:
    geo = locator(mount_pitch_deg=-90.0)
    state = state_at(agl_m=50.0, rpy_deg=(5, -3, 10), gimbal_q_ned_cam=euler_q(0.0, -45.0, 180.0))
    target = geo.locate_pixel((195.0, 150.0), state)
    np.testing.assert_allclose(target.pos_ned_m, (-50.0, 0.0, 0.0), atol=1e-6)


def test_detection_anchor_bottom_centre_vs_centroid() -> None:
    det = Detection((180.0, 130.0, 210.0, 170.0), 0.9)
    state = state_at(agl_m=100.0)
    bottom = locator(box_anchor="bottom_centre").locate(det, state)
    centroid = locator(box_anchor="centroid", target_height_m=0.0).locate(det, state)
    assert bottom.detection is det
    # At nadir the image bottom is south; the bottom centre lies about 20 px * 100/338 m south.
    assert bottom.pos_ned_m[0] == pytest.approx(-20.0 * 100.0 / 338.6, rel=0.02)
    assert centroid.pos_ned_m[0] == pytest.approx(0.0, abs=1e-6)


def test_centroid_anchor_undoes_the_height_parallax() -> None:
    # A vehicle's 3-D centre 0.75 m above the ground, seen obliquely, projects farther away.
    geo = locator(box_anchor="centroid", target_height_m=1.5, mount_pitch_deg=-60.0)
    state = state_at(agl_m=100.0)
    truth = np.array([40.0, 5.0, -0.75])
    uv, _ = geo.camera.project_ned(truth[None], [0.0, 0.0, -100.0], state.q_ned_frd)
    box = (uv[0, 0] - 5, uv[0, 1] - 5, uv[0, 0] + 5, uv[0, 1] + 5)
    target = geo.locate(Detection(box, 0.8), state)
    np.testing.assert_allclose(target.pos_ned_m[:2], truth[:2], atol=1e-6)


@pytest.mark.parametrize(
    ("overrides", "pixel", "state_kwargs", "reason"),
    [
        ({"mount_pitch_deg": 0.0}, (195.0, 100.0), {}, GeoRejectReason.ABOVE_HORIZON),
        ({"mount_pitch_deg": 0.0}, (195.0, 150.0), {}, GeoRejectReason.ABOVE_HORIZON),
        ({"mount_pitch_deg": -10.0, "max_range_m": 300.0}, (195.0, 150.0), {}, GeoRejectReason.BEYOND_MAX_RANGE),
        ({}, (195.0, 150.0), {"stale": True, "age_ms": 900.0}, GeoRejectReason.STALE_STATE),
        ({}, (float("nan"), 150.0), {}, GeoRejectReason.BAD_INPUT),
        ({"ground_alt_amsl_m": HOME_AMSL + 150.0}, (195.0, 150.0), {}, GeoRejectReason.CAMERA_BELOW_GROUND),
    ],
    ids=["above-horizon", "at-horizon", "beyond-range", "stale", "nan-pixel", "camera-below-ground"],
)
def test_rejections_carry_a_reason(overrides: dict, pixel: tuple[float, float], state_kwargs: dict,
                                   reason: GeoRejectReason) -> None:
    with pytest.raises(GeoRejected) as info:
        locator(**overrides).locate_pixel(pixel, state_at(agl_m=100.0, **state_kwargs))
    assert info.value.reason is reason and info.value.detail


def test_bad_quaternion_is_rejected_not_raised_as_crash() -> None:
    state = state_at()
    bad = type(state)(**{**state.__dict__, "q_ned_frd": (0.0, 0.0, 0.0, 0.0)})
    with pytest.raises(GeoRejected, match="q_ned_frd"):
        locator().locate_pixel((10.0, 10.0), bad)


def test_locate_all_keeps_good_and_reports_bad() -> None:
    geo = locator(mount_pitch_deg=-20.0)  # the image top looks above the horizon
    dets = [Detection((190, 280, 200, 300), 0.9), Detection((190, 0, 200, 5), 0.8)]
    targets, rejected = geo.locate_all(dets, state_at())
    assert len(targets) == 1 and targets[0].detection is dets[0]
    assert len(rejected) == 1 and rejected[0][1].reason is GeoRejectReason.ABOVE_HORIZON
    assert geo.locate_all([], state_at()) == ([], [])


def test_origin_latches_at_first_state_at_home_altitude() -> None:
    geo = Geolocator(GeoSettings())
    assert geo.origin is None
    state = state_at(10.0, 20.0, 80.0)
    geo.locate_pixel((195.0, 150.0), state)
    assert geo.origin is not None
    assert geo.origin.lat_deg == state.lat_deg and geo.origin.alt_amsl_m == pytest.approx(HOME_AMSL)


def _write_sloped_grid(path: Path, slope_north: float) -> None:
    """Terrain rising ``slope_north`` metres per metre northwards from HOME_AMSL at the origin."""
    north = np.linspace(-500.0, 500.0, 41)
    east = np.linspace(-500.0, 500.0, 41)
    lat, _, _ = pymap3d.ned2geodetic(north, 0.0 * north, 0.0, LAT0, LON0, HOME_AMSL)
    _, lon, _ = pymap3d.ned2geodetic(0.0 * east, east, 0.0, LAT0, LON0, HOME_AMSL)
    heights = HOME_AMSL + slope_north * north[:, None] + 0.0 * east[None, :]
    np.savez(path, lat_deg=lat, lon_deg=lon, height_amsl_m=heights)


def test_sloped_terrain_grid_file(tmp_path: Path) -> None:
    grid_file = tmp_path / "terrain.npz"
    _write_sloped_grid(grid_file, slope_north=0.2)
    geo = locator(terrain_grid_file=grid_file, mount_pitch_deg=-45.0)
    target = geo.locate_pixel((195.0, 150.0), state_at(agl_m=100.0))
    # Ray from (0, 0, -100) at 45 deg: down = -100 + n, ground down = -0.2 n  => n = 100 / 1.2.
    n = 100.0 / 1.2
    np.testing.assert_allclose(target.pos_ned_m, (n, 0.0, -0.2 * n), atol=0.05)
    assert target.alt_amsl_m == pytest.approx(HOME_AMSL + 0.2 * n, abs=0.05)


def test_terrain_grid_file_errors_name_the_problem(tmp_path: Path) -> None:
    bad = tmp_path / "bad.npz"
    np.savez(bad, lat_deg=np.arange(3.0))
    with pytest.raises(ValueError, match="lacks arrays"):
        TerrainGrid.from_file(bad)
    with pytest.raises(ValueError, match="cannot read"):
        TerrainGrid.from_file(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match="strictly increasing"):
        TerrainGrid(np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.zeros((2, 2)))


def test_terrain_report_hook_raises_the_ground() -> None:
    geo = locator()
    lat, lon, _ = pymap3d.ned2geodetic(0.0, 0.0, 0.0, LAT0, LON0, HOME_AMSL)
    geo.add_terrain_report(float(lat), float(lon), HOME_AMSL + 20.0)
    geo.add_terrain_report(float(lat), float(lon), float("nan"))  # ignored
    target = geo.locate_pixel((195.0, 150.0), state_at(agl_m=100.0))
    assert target.alt_amsl_m == pytest.approx(HOME_AMSL + 20.0, abs=0.01)
    assert target.pos_ned_m[2] == pytest.approx(-20.0, abs=0.01)


def test_range_sensor_check_inflates_uncertainty_and_ground_mode_moves_the_plane() -> None:
    state_ok = state_at(agl_m=100.0, range_to_ground_m=100.5)
    state_bad = state_at(agl_m=100.0, range_to_ground_m=80.0)
    checked = locator(range_sensor="check", mount_pitch_deg=-70.0)
    base = checked.locate_pixel((195.0, 150.0), state_ok)
    worse = checked.locate_pixel((195.0, 150.0), state_bad)
    assert worse.h_acc_m > 2.0 * base.h_acc_m and worse.v_acc_m > 10.0
    assert worse.pos_ned_m == pytest.approx(base.pos_ned_m)
    ground = locator(range_sensor="ground", mount_pitch_deg=-90.0).locate_pixel((195.0, 150.0), state_bad)
    assert ground.pos_ned_m[2] == pytest.approx(-20.0)
    tilted = locator(range_sensor="ground").locate_pixel(
        (195.0, 150.0), state_at(agl_m=100.0, rpy_deg=(35, 0, 0), range_to_ground_m=80.0))
    assert tilted.pos_ned_m[2] == pytest.approx(0.0)  # too tilted: the range sensor is ignored


def test_footprint_contains_the_nadir_and_not_far_points() -> None:
    geo = locator(mount_pitch_deg=-80.0)
    fp = geo.footprint(state_at(agl_m=100.0))
    assert fp is not None
    assert fp.contains(np.array([[17.6, 0.0], [0.0, 0.0], [500.0, 0.0], [0.0, 200.0]])).tolist() == [
        True, True, False, False]
    assert locator(mount_pitch_deg=60.0).footprint(state_at()) is None  # looking at the sky
