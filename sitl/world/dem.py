"""Export of the world's TRUE terrain as a DEM GeoTIFF (what a survey would hand the payload).

Format: single band float32, heights in metres above mean sea level (the simulated world has
zero geoid separation, so also ellipsoidal heights), CRS EPSG:4326 (WGS 84 latitude/longitude in
degrees), north-up with square-ish cells of ``cell_m`` metres, pixel-is-area (the affine
transform maps a pixel's outer corner; its height is sampled at the pixel centre). It covers the
world square ``|north|, |east| <= size_m / 2`` about the origin.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from payload_app.geo.frames import geodetic_to_ned, ned_to_geodetic
from sitl.world.world import World

DEM_CELL_M = 5.0
"""Default cell of the exported DEM (the terrain's hills are ~100 m across: 5 m is smooth enough)."""


def write_dem(world: World, path: str | Path, cell_m: float = DEM_CELL_M) -> Path:
    """Write the world's terrain to ``path`` as a GeoTIFF (see the module docstring); returns the path."""
    import rasterio
    from rasterio.transform import Affine

    half = world.settings.size_m / 2.0
    o = world.origin
    lat, lon, _ = ned_to_geodetic(np.array([[-half, -half, 0.0], [half, half, 0.0]]), o)
    lat_s, lat_n, lon_w, lon_e = float(lat[0]), float(lat[1]), float(lon[0]), float(lon[1])
    rows = max(2, int(np.ceil(2.0 * half / cell_m)))
    cols = rows
    dlat, dlon = (lat_n - lat_s) / rows, (lon_e - lon_w) / cols
    lat_c = lat_n - (np.arange(rows) + 0.5) * dlat
    lon_c = lon_w + (np.arange(cols) + 0.5) * dlon
    lon_g, lat_g = np.meshgrid(lon_c, lat_c)
    ned = geodetic_to_ned(lat_g.ravel(), lon_g.ravel(), np.full(lat_g.size, o.alt_amsl_m), o)
    heights = (o.alt_amsl_m + world.terrain.height_m(ned[:, 0], ned[:, 1])).reshape(rows, cols).astype(np.float32)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with rasterio.open(out, "w", driver="GTiff", height=rows, width=cols, count=1, dtype="float32",
                       crs="EPSG:4326", transform=Affine(dlon, 0.0, lon_w, 0.0, -dlat, lat_n)) as dst:
        dst.write(heights, 1)
        dst.update_tags(units="m", vertical_datum="AMSL (zero geoid separation)", source="sitl world terrain")
    return out
