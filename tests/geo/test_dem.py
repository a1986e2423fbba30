"""DEM GeoTIFF terrain (geo.terrain_file): ray/DEM intersection against an analytic surface, bad files,
and the flat-plane uncertainty."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pymap3d
import pytest
import rasterio
from rasterio.transform import Affine
from scipy.optimize import brentq

from payload_app.config import ConfigError, config_from_mapping
from payload_app.geo.dem import DemGrid
from payload_app.geo.frames import GeoOrigin
from payload_app.geo.geolocate import Geolocator
from payload_app.geo.settings import GeoSettings
from tests.geo.helpers import HOME_AMSL, LAT0, LON0, state_at

ORIGIN = GeoOrigin(LAT0, LON0, HOME_AMSL)


def north_up(west: float, north: float, dx: float, dy: float) -> Affine:
    return Affine(dx, 0.0, west, 0.0, -dy, north)
CELL_DEG = 2e-5  # about 2.2 m north, 1.5 m east


def analytic_height_m(north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
    """Rolling hills plus a tilt, metres above home: smooth, ~12 m peak to peak over 600 m."""
    return 4.0 * np.sin(north_m / 60.0) * np.cos(east_m / 80.0) + 0.02 * north_m


def write_geographic_dem(path: Path, crs: str = "EPSG:4326") -> None:
    lat_n, lon_w = LAT0 + 0.003, LON0 - 0.004
    rows, cols = 300, 400
    lat_c = lat_n - (np.arange(rows) + 0.5) * CELL_DEG
    lon_c = lon_w + (np.arange(cols) + 0.5) * CELL_DEG
    lon_g, lat_g = np.meshgrid(lon_c, lat_c)
    n, e, _ = pymap3d.geodetic2ned(lat_g, lon_g, HOME_AMSL, LAT0, LON0, HOME_AMSL)
    heights = (HOME_AMSL + analytic_height_m(n, e)).astype(np.float32)
    with rasterio.open(path, "w", driver="GTiff", height=rows, width=cols, count=1, dtype="float32", crs=crs,
                       transform=north_up(lon_w, lat_n, CELL_DEG, CELL_DEG), nodata=-9999.0) as dst:
        dst.write(heights, 1)


def write_utm_dem(path: Path) -> None:
    """The same surface in UTM zone 32N (EPSG:32632), 2 m cells."""
    from rasterio.warp import transform

    (x0,), (y0,) = transform("EPSG:4326", "EPSG:32632", [LON0], [LAT0])
    rows = cols = 300
    west, north = x0 - 300.0, y0 + 300.0
    xc = west + (np.arange(cols) + 0.5) * 2.0
    yc = north - (np.arange(rows) + 0.5) * 2.0
    xg, yg = np.meshgrid(xc, yc)
    lon, lat = transform("EPSG:32632", "EPSG:4326", xg.ravel().tolist(), yg.ravel().tolist())
    n, e, _ = pymap3d.geodetic2ned(np.array(lat), np.array(lon), HOME_AMSL, LAT0, LON0, HOME_AMSL)
    heights = (HOME_AMSL + analytic_height_m(n, e)).reshape(rows, cols).astype(np.float32)
    with rasterio.open(path, "w", driver="GTiff", height=rows, width=cols, count=1, dtype="float32",
                       crs="EPSG:32632", transform=north_up(west, north, 2.0, 2.0)) as dst:
        dst.write(heights, 1)


def analytic_hit(geo: Geolocator, uv: tuple[float, float], north_m: float, east_m: float, agl_m: float,
                 yaw_deg: float) -> np.ndarray:
    """Where the pixel's ray meets the analytic surface (solved to a micrometre)."""
    state = state_at(north_m, east_m, agl_m, rpy_deg=(0.0, 0.0, yaw_deg))
    pose = geo.pose(state)
    ray = geo.camera.optical_rays(np.array([uv]))[0] @ pose.r_ned_optical.T
    cam = pose.cam_pos_ned_m

    def clearance(s: float) -> float:
        p = cam + s * ray
        return float(-analytic_height_m(p[0], p[1]) - p[2])

    s = brentq(clearance, 1.0, 1000.0, xtol=1e-6)
    return cam + s * ray


@pytest.mark.parametrize("writer", [write_geographic_dem, write_utm_dem], ids=["epsg4326", "utm32n"])
def test_ray_meets_the_dem_where_it_meets_the_analytic_surface(tmp_path: Path, writer) -> None:  # type: ignore[no-untyped-def]
    dem = tmp_path / "dem.tif"
    writer(dem)
    geo = Geolocator(GeoSettings(terrain_file=dem, mount_pitch_deg=-60.0), origin=ORIGIN)
    flat = Geolocator(GeoSettings(mount_pitch_deg=-60.0), origin=ORIGIN)
    rng = np.random.default_rng(3)
    errors, flat_errors = [], []
    for _ in range(12):
        uv = (float(rng.uniform(20, 370)), float(rng.uniform(20, 280)))
        n0, e0, yaw = float(rng.uniform(-80, 80)), float(rng.uniform(-80, 80)), float(rng.uniform(0, 360))
        expected = analytic_hit(geo, uv, n0, e0, 100.0, yaw)
        got = geo.locate_pixel(uv, state_at(n0, e0, 100.0, rpy_deg=(0.0, 0.0, yaw)))
        errors.append(np.linalg.norm(np.asarray(got.pos_ned_m) - expected))
        assumed = flat.locate_pixel(uv, state_at(n0, e0, 100.0, rpy_deg=(0.0, 0.0, yaw)))
        flat_errors.append(np.linalg.norm(np.asarray(assumed.pos_ned_m[:2]) - expected[:2]))
        assert got.alt_amsl_m == pytest.approx(HOME_AMSL - expected[2], abs=0.05)
    # bilinear cells of ~2 m on hills of 60-80 m scale: centimetres; a flat plane would be metres off
    assert max(errors) < 0.1, errors
    assert max(flat_errors) > 2.0, flat_errors


def test_batched_ground_points_are_the_one_ray_answers(tmp_path: Path) -> None:
    """``ground_points_of_poses`` (every ray of many poses through the DEM at once, as the boresight
    calibration uses it) gives each ray the answer of locating it alone, also where the ray leaves
    the DEM and each pose's own flat plane stands in; rejected rays are NaN in both."""
    dem = tmp_path / "dem.tif"
    write_geographic_dem(dem)  # about 330 m north-south, 300 m east-west around the origin
    geo = Geolocator(GeoSettings(terrain_file=dem, mount_pitch_deg=-45.0), origin=ORIGIN)
    rng = np.random.default_rng(5)
    poses, uv, index = [], [], []
    for k in range(8):  # some poses near the DEM's edge look off it
        n0, e0 = float(rng.uniform(-200, 200)), float(rng.uniform(-200, 200))
        poses.append(geo.pose(state_at(n0, e0, float(rng.uniform(60, 150)),
                                       rpy_deg=(0.0, 0.0, float(rng.uniform(0, 360))))))
        for _ in range(6):
            uv.append((float(rng.uniform(0, 390)), float(rng.uniform(-200, 300))))  # some above the horizon
            index.append(k)
    uv_px = np.array(uv)
    batch = geo.ground_points_of_poses(uv_px, poses, np.array(index), point_height_m=0.75)
    one = np.vstack([geo.ground_points(uv_px[j:j + 1], poses[index[j]], point_height_m=0.75) for j in range(len(uv))])
    np.testing.assert_allclose(batch, one, atol=1e-9)
    hits = np.isfinite(batch).all(axis=1)
    assert 0 < hits.sum() < len(uv)
    off_dem = hits & ~np.isfinite(geo._terrain_down_at(batch[:, :2], np.nan))
    assert off_dem.any()  # located on their pose's flat plane
    np.testing.assert_allclose(batch[off_dem, 2], [poses[index[j]].ground_down_m for j in np.flatnonzero(off_dem)])


def test_dem_reader_interpolates_and_answers_nan_outside(tmp_path: Path) -> None:
    dem = tmp_path / "dem.tif"
    write_geographic_dem(dem)
    grid = DemGrid(dem)
    lat, lon, _ = pymap3d.ned2geodetic(np.array([10.0, -50.0]), np.array([20.0, 30.0]), 0.0, LAT0, LON0, HOME_AMSL)
    np.testing.assert_allclose(grid.height_amsl_m(lat, lon),
                               HOME_AMSL + analytic_height_m(np.array([10.0, -50.0]), np.array([20.0, 30.0])),
                               atol=0.02)
    assert np.isnan(grid.height_amsl_m(LAT0 + 0.1, LON0))
    assert grid.crs == "EPSG:4326"


def test_flat_plane_says_so_in_the_uncertainty(tmp_path: Path) -> None:
    dem = tmp_path / "dem.tif"
    write_geographic_dem(dem)
    state = state_at(0.0, 0.0, 100.0)
    with_dem = Geolocator(GeoSettings(terrain_file=dem, mount_pitch_deg=-70.0), origin=ORIGIN)
    on_dem = with_dem.locate_pixel((300, 50), state)
    flat = Geolocator(GeoSettings(mount_pitch_deg=-70.0), origin=ORIGIN).locate_pixel((300, 50), state)
    assert flat.h_acc_m > on_dem.h_acc_m + 0.5  # ~35 deg off nadir: 3 m of unknown height is ~2 m across
    assert flat.v_acc_m == pytest.approx(np.hypot(1.0, 3.0)) and on_dem.v_acc_m == pytest.approx(1.0)
    exact = Geolocator(GeoSettings(mount_pitch_deg=-70.0, flat_ground_sigma_m=0.0), origin=ORIGIN)
    assert exact.locate_pixel((300, 50), state).v_acc_m == pytest.approx(1.0)


def test_corrupt_geotiff_gives_a_clear_error(tmp_path: Path) -> None:
    corrupt = tmp_path / "corrupt.tif"
    corrupt.write_bytes(b"II*\x00" + b"\x07" * 200)
    with pytest.raises(ValueError, match=r"corrupt.tif: cannot read the DEM GeoTIFF"):
        Geolocator(GeoSettings(terrain_file=corrupt))
    truncated = tmp_path / "truncated.tif"
    write_geographic_dem(truncated)
    truncated.write_bytes(truncated.read_bytes()[:3000])
    with pytest.raises(ValueError, match=r"truncated\.tif: cannot read the DEM GeoTIFF"):
        Geolocator(GeoSettings(terrain_file=truncated))


def test_dem_without_crs_or_heights_is_refused(tmp_path: Path) -> None:
    no_crs = tmp_path / "nocrs.tif"
    with rasterio.open(no_crs, "w", driver="GTiff", height=4, width=4, count=1, dtype="float32",
                       transform=north_up(LON0, LAT0, 1e-4, 1e-4)) as dst:
        dst.write(np.zeros((4, 4), np.float32), 1)
    with pytest.raises(ValueError, match="no CRS"):
        DemGrid(no_crs)
    empty = tmp_path / "empty.tif"
    with rasterio.open(empty, "w", driver="GTiff", height=4, width=4, count=1, dtype="float32", crs="EPSG:4326",
                       transform=north_up(LON0, LAT0, 1e-4, 1e-4), nodata=-1.0) as dst:
        dst.write(np.full((4, 4), -1.0, np.float32), 1)
    with pytest.raises(ValueError, match="no valid heights"):
        DemGrid(empty)


def test_profile_key_is_checked_at_load_naming_it(tmp_path: Path) -> None:
    not_tiff = tmp_path / "heights.txt"
    not_tiff.write_text("488 489 490\n")
    with pytest.raises(ConfigError, match=r"geo.terrain_file .*not a GeoTIFF"):
        config_from_mapping({"geo": {"terrain_file": str(not_tiff)}})
    with pytest.raises(ConfigError, match=r"geo.terrain_file .*cannot read the DEM file"):
        config_from_mapping({"geo": {"terrain_file": str(tmp_path / "missing.tif")}})
    with pytest.raises(ConfigError, match="give one terrain source"):
        dem = tmp_path / "dem.tif"
        write_geographic_dem(dem)
        config_from_mapping({"geo": {"terrain_file": str(dem), "terrain_grid_file": str(tmp_path / "t.npz")}})
