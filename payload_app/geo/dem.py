"""Ground heights from a DEM GeoTIFF (``geo.terrain_file``), read with rasterio.

The raster's first band holds heights in metres above mean sea level (AMSL); cells equal to the
band's nodata value (or NaN) are unknown. Any CRS rasterio understands works: a geographic CRS
(e.g. EPSG:4326) is indexed by latitude/longitude directly, a projected one (e.g. UTM) through
``rasterio.warp.transform`` of each query. The grid must be north-up (no rotation terms in the
affine transform). Heights are bilinear between cell centres; outside the raster: NaN, so the
geolocator falls back to its next source (TERRAIN_REPORT, then the flat plane).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import RegularGridInterpolator

TIFF_MAGIC = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")
"""Little/big-endian TIFF and BigTIFF signatures (checked cheaply when the profile is validated)."""


def looks_like_tiff(path: Path) -> bool:
    """True when ``path`` starts with a TIFF or BigTIFF signature."""
    with open(path, "rb") as f:
        return f.read(4) in TIFF_MAGIC


class DemGrid:
    """Bilinear AMSL heights from a DEM GeoTIFF (see the module docstring).

    ``height_amsl_m(lat_deg, lon_deg)`` broadcasts its inputs; ``bounds`` is the raster's extent
    in its CRS, ``crs`` the CRS string.
    """

    def __init__(self, path: str | Path) -> None:
        import rasterio
        from rasterio.errors import RasterioError

        self.path = Path(path)
        try:
            with rasterio.open(self.path) as src:
                if src.crs is None:
                    raise ValueError(f"{self.path}: the DEM has no CRS (georeference it, e.g. EPSG:4326)")
                t = src.transform
                if t.b != 0 or t.d != 0 or t.a <= 0 or t.e >= 0:
                    raise ValueError(f"{self.path}: the DEM must be a north-up grid without rotation "
                                     f"(affine transform {tuple(t)[:6]})")
                if src.width < 2 or src.height < 2:
                    raise ValueError(f"{self.path}: the DEM needs at least 2 x 2 cells, has {src.width} x {src.height}")
                band = src.read(1, masked=True).astype(np.float64)
                self.crs = src.crs.to_string()
                self._geographic = bool(src.crs.is_geographic)
                self._crs = src.crs
                self.bounds = tuple(src.bounds)
                cols = t.c + (np.arange(src.width) + 0.5) * t.a
                rows = t.f + (np.arange(src.height) + 0.5) * t.e
        except RasterioError as exc:
            raise ValueError(f"{self.path}: cannot read the DEM GeoTIFF: {exc}") from None
        except OSError as exc:
            raise ValueError(f"{self.path}: cannot read the DEM GeoTIFF: {exc}") from None
        heights = np.ma.filled(band, np.nan)
        if not np.isfinite(heights).any():
            raise ValueError(f"{self.path}: the DEM holds no valid heights (all nodata)")
        # rows run north -> south; the interpolator wants increasing axes
        self._interp = RegularGridInterpolator((rows[::-1], cols), heights[::-1], method="linear",
                                               bounds_error=False, fill_value=np.nan)

    def _to_crs(self, lat: np.ndarray, lon: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Geodetic degrees -> (y, x) in the DEM's CRS."""
        if self._geographic:
            return lat, lon
        from rasterio.warp import transform

        xs, ys = transform("EPSG:4326", self._crs, lon.ravel().tolist(), lat.ravel().tolist())
        return np.asarray(ys).reshape(lat.shape), np.asarray(xs).reshape(lat.shape)

    def height_amsl_m(self, lat_deg: Any, lon_deg: Any) -> np.ndarray:
        lat, lon = np.broadcast_arrays(np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float))
        y, x = self._to_crs(lat, lon)
        out = self._interp(np.stack([np.ravel(y), np.ravel(x)], axis=-1))
        return np.asarray(out).reshape(lat.shape)
