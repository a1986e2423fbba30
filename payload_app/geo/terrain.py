"""Ground-height sources (AMSL) and ray/terrain intersection.

A :class:`GroundModel` answers ``height_amsl_m(lat_deg, lon_deg)`` with NaN where it does not
know. Sources: a height-grid file (:class:`TerrainGrid`), heights the autopilot reported with
TERRAIN_REPORT (:class:`TerrainReports`), and :class:`GroundChain` that asks them in order. The
flat home-altitude plane is the geolocator's fallback when every source answers NaN.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol

import numpy as np
from scipy.interpolate import RegularGridInterpolator

_M_PER_DEG_LAT = 111_320.0


class GroundModel(Protocol):
    """Terrain height above mean sea level; NaN where unknown. Inputs and output broadcast."""

    def height_amsl_m(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray: ...


class TerrainGrid:
    """Bilinear heights from a regular latitude/longitude grid.

    File format (``.npz``): ``lat_deg`` (H,) and ``lon_deg`` (W,) strictly increasing,
    ``height_amsl_m`` (H, W) metres above mean sea level. Outside the grid: NaN.
    """

    def __init__(self, lat_deg: np.ndarray, lon_deg: np.ndarray, height_amsl_m: np.ndarray) -> None:
        lat = np.asarray(lat_deg, dtype=float)
        lon = np.asarray(lon_deg, dtype=float)
        h = np.asarray(height_amsl_m, dtype=float)
        if lat.ndim != 1 or lon.ndim != 1 or lat.size < 2 or lon.size < 2:
            raise ValueError(f"terrain grid axes must be 1-D with >= 2 values, got {lat.shape} and {lon.shape}")
        if h.shape != (lat.size, lon.size):
            raise ValueError(f"height_amsl_m has shape {h.shape}; expected (len(lat_deg), len(lon_deg)) = "
                             f"{(lat.size, lon.size)}")
        if np.any(np.diff(lat) <= 0) or np.any(np.diff(lon) <= 0):
            raise ValueError("terrain grid axes lat_deg and lon_deg must be strictly increasing")
        self._interp = RegularGridInterpolator((lat, lon), h, method="linear", bounds_error=False,
                                               fill_value=np.nan)

    @classmethod
    def from_file(cls, path: str | Path) -> TerrainGrid:
        """Load a ``.npz`` grid; raises ValueError naming the file and what is missing."""
        try:
            with np.load(Path(path)) as data:
                missing = [k for k in ("lat_deg", "lon_deg", "height_amsl_m") if k not in data]
                if missing:
                    raise ValueError(f"{path}: terrain grid lacks arrays {missing}; "
                                     "needs lat_deg (H,), lon_deg (W,), height_amsl_m (H, W)")
                return cls(data["lat_deg"], data["lon_deg"], data["height_amsl_m"])
        except (OSError, EOFError) as exc:
            raise ValueError(f"{path}: cannot read terrain grid: {exc}") from None

    def height_amsl_m(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
        lat, lon = np.broadcast_arrays(np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float))
        out = self._interp(np.stack([lat.ravel(), lon.ravel()], axis=-1))
        return np.asarray(out).reshape(lat.shape)


class TerrainReports:
    """Heights from MAVLink TERRAIN_REPORT (``terrain_height`` is AMSL, metres).

    Keeps the newest ``capacity`` reports; a query is answered by the nearest report within
    ``radius_m`` (equirectangular distance), NaN otherwise.
    """

    def __init__(self, radius_m: float = 60.0, capacity: int = 64) -> None:
        if radius_m <= 0:
            raise ValueError(f"radius_m = {radius_m}: must be > 0")
        self.radius_m = radius_m
        self._reports: deque[tuple[float, float, float]] = deque(maxlen=capacity)

    def add(self, lat_deg: float, lon_deg: float, terrain_height_amsl_m: float) -> None:
        """Record one report; non-finite values are ignored (TERRAIN_REPORT sends NaN when unknown)."""
        if np.isfinite(lat_deg) and np.isfinite(lon_deg) and np.isfinite(terrain_height_amsl_m):
            self._reports.append((float(lat_deg), float(lon_deg), float(terrain_height_amsl_m)))

    def __len__(self) -> int:
        return len(self._reports)

    def height_amsl_m(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
        lat, lon = np.broadcast_arrays(np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float))
        if not self._reports:
            return np.full(lat.shape, np.nan)
        rep = np.asarray(self._reports)
        dn = (lat[..., None] - rep[:, 0]) * _M_PER_DEG_LAT
        de = (lon[..., None] - rep[:, 1]) * _M_PER_DEG_LAT * np.cos(np.radians(rep[:, 0]))
        dist = np.hypot(dn, de)
        nearest = np.argmin(dist, axis=-1)
        heights = rep[nearest, 2]
        return np.where(np.take_along_axis(dist, nearest[..., None], -1)[..., 0] <= self.radius_m, heights, np.nan)


class GroundChain:
    """Ask each source in order; the first finite answer wins (NaN if none knows)."""

    def __init__(self, sources: Sequence[GroundModel]) -> None:
        self.sources = tuple(sources)

    def height_amsl_m(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
        lat, lon = np.broadcast_arrays(np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float))
        out = np.full(lat.shape, np.nan)
        for source in self.sources:
            missing = np.isnan(out)
            if not missing.any():
                break
            out = np.where(missing, source.height_amsl_m(lat, lon), out)
        return out


def intersect_ray_with_surface(
    cam_pos_ned_m: np.ndarray,
    ray_ned: np.ndarray,
    ground_down_at: Callable[[np.ndarray], np.ndarray],
    max_range_m: float,
    step_m: float = 5.0,
    tol_m: float = 1e-3,
) -> float | None:
    """Slant distance along a unit NED ray to its first crossing of a terrain surface.

    ``ground_down_at((K, 2) north/east metres) -> (K,)`` gives the terrain's NED down coordinate.
    The ray is sampled every ``step_m`` up to ``max_range_m`` (one vectorised call); the first
    bracket where it passes below the surface is refined by the Illinois variant of regula falsi
    (a smooth surface is nearly linear over a step, so a few evaluations reach ``tol_m`` of
    clearance). Returns None when the camera is not above the surface or the ray does not reach
    it within range.
    """
    s = np.arange(0.0, max_range_m + step_m, step_m)
    pts = cam_pos_ned_m[None, :] + s[:, None] * ray_ned[None, :]
    clearance = ground_down_at(pts[:, :2]) - pts[:, 2]  # > 0 while the ray is above the terrain
    if not np.isfinite(clearance[0]) or clearance[0] <= 0:
        return None
    below = np.flatnonzero(~(clearance > 0))
    if below.size == 0:
        return None
    i = int(below[0])
    if not np.isfinite(clearance[i]):
        return None

    def f(dist: float) -> float:
        p = cam_pos_ned_m + dist * ray_ned
        return float(ground_down_at(p[None, :2])[0] - p[2])

    a, b, fa, fb = float(s[i - 1]), float(s[i]), float(clearance[i - 1]), float(clearance[i])
    root = b
    side = 0
    for _ in range(40):
        root = (a * fb - b * fa) / (fb - fa) if fb != fa else 0.5 * (a + b)
        fr = f(root)
        if not np.isfinite(fr):
            return None
        if abs(fr) <= tol_m or b - a <= tol_m:
            break
        if fr > 0:  # still above the surface: the crossing is beyond root
            a, fa = root, fr
            if side == 1:
                fb *= 0.5
            side = 1
        else:
            b, fb = root, fr
            if side == -1:
                fa *= 0.5
            side = -1
    return root if root <= max_range_m else None
