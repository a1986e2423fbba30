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


def intersect_rays_with_surface(
    cam_pos_ned_m: np.ndarray,
    rays_ned: np.ndarray,
    ground_down_at: Callable[[np.ndarray, np.ndarray], np.ndarray],
    max_range_m: float,
    step_m: float = 5.0,
    tol_m: float = 1e-3,
) -> np.ndarray:
    """Slant distances along unit NED rays to their first crossing of a terrain surface, all at once.

    ``cam_pos_ned_m`` (3,) or (K, 3): where each ray starts; ``rays_ned`` (K, 3) unit vectors;
    ``ground_down_at((M, 2) north/east metres, (M,) ray index) -> (M,)`` gives the terrain's NED
    down coordinate (called with every ray's points together; the index lets a ray have its own
    fallback where the terrain is unknown). Each ray is sampled every ``step_m`` up to
    ``max_range_m``; its first bracket where it passes below the surface is refined by the
    Illinois variant of regula falsi (a smooth surface is nearly linear over a step, so a few
    evaluations reach ``tol_m`` of clearance), every ray stopping on its own. Returns (K,) slant
    metres, NaN where the start is not above the surface or the ray does not reach it within range.
    """
    rays = np.asarray(rays_ned, dtype=float).reshape(-1, 3)
    k = len(rays)
    cams = np.broadcast_to(np.asarray(cam_pos_ned_m, dtype=float), (k, 3))
    out = np.full(k, np.nan)
    if k == 0:
        return out
    s = np.arange(0.0, max_range_m + step_m, step_m)
    pts = cams[:, None, :] + s[None, :, None] * rays[:, None, :]  # (K, S, 3)
    ray_of_point = np.repeat(np.arange(k), len(s))
    clearance = ground_down_at(pts[..., :2].reshape(-1, 2), ray_of_point).reshape(k, len(s)) - pts[..., 2]  # > 0: above
    below = ~(clearance > 0)
    has = below.any(axis=1) & np.isfinite(clearance[:, 0]) & (clearance[:, 0] > 0)
    i = np.argmax(below, axis=1)
    rows = np.flatnonzero(has & np.isfinite(clearance[np.arange(k), i]))
    if rows.size == 0:
        return out
    i = i[rows]
    a, b = s[i - 1], s[i]
    fa, fb = clearance[rows, i - 1], clearance[rows, i]
    root = b.copy()
    side = np.zeros(rows.size, dtype=int)
    active = np.ones(rows.size, dtype=bool)
    for _ in range(40):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(fb[idx] != fa[idx], (a[idx] * fb[idx] - b[idx] * fa[idx]) / (fb[idx] - fa[idx]),
                         0.5 * (a[idx] + b[idx]))
        root[idx] = r
        p = cams[rows[idx]] + r[:, None] * rays[rows[idx]]
        fr = ground_down_at(p[:, :2], rows[idx]) - p[:, 2]
        bad = ~np.isfinite(fr)
        root[idx[bad]] = np.nan
        done = bad | (np.abs(fr) <= tol_m) | (b[idx] - a[idx] <= tol_m)
        active[idx[done]] = False
        go = ~done
        above = go & (fr > 0)  # still above the surface: the crossing is beyond root
        under = go & ~(fr > 0)
        j = idx[above]
        fb[j] = np.where(side[j] == 1, 0.5 * fb[j], fb[j])
        a[j], fa[j], side[j] = r[above], fr[above], 1
        j = idx[under]
        fa[j] = np.where(side[j] == -1, 0.5 * fa[j], fa[j])
        b[j], fb[j], side[j] = r[under], fr[under], -1
    out[rows] = np.where(root <= max_range_m, root, np.nan)
    return out


def intersect_ray_with_surface(
    cam_pos_ned_m: np.ndarray,
    ray_ned: np.ndarray,
    ground_down_at: Callable[[np.ndarray], np.ndarray],
    max_range_m: float,
    step_m: float = 5.0,
    tol_m: float = 1e-3,
) -> float | None:
    """:func:`intersect_rays_with_surface` for one ray (``ground_down_at((M, 2) north/east) -> (M,)``):
    its slant distance, None where it has none."""
    hit = float(intersect_rays_with_surface(cam_pos_ned_m, np.asarray(ray_ned, dtype=float)[None, :],
                                            lambda ne, _ray: ground_down_at(ne), max_range_m, step_m, tol_m)[0])
    return hit if np.isfinite(hit) else None
