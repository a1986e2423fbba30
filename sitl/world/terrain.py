"""Ground height of the world and the intersection of rays with it.

Heights are metres *up* above the origin's height; NED ``down`` of a ground point is
``-height_m(n, e)``. The terrain is flat, a plane, or a smooth random height grid
(bicubic interpolation of random samples) - always gentle enough for a fixed-point ray march.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import RectBivariateSpline

from sitl.world.settings import TerrainSettings

LOOKUP_CELL_M = 2.0
"""Cell of the precomputed height raster that ray marching reads (bilinear; the hills are ~100 m
across, so its error is a few millimetres)."""


class Terrain:
    """``height_m(north_m, east_m)`` over a square world of side ``size_m`` centred on the origin."""

    def __init__(self, settings: TerrainSettings, size_m: float, rng: np.random.Generator) -> None:
        self.settings = settings
        self._slope = np.tan(np.radians([settings.slope_north_deg, settings.slope_east_deg]))
        self._spline: RectBivariateSpline | None = None
        if settings.kind == "grid":
            n_cells = max(4, int(np.ceil(size_m * 1.5 / settings.grid_cell_m)) + 1)
            axis = np.linspace(-0.75 * size_m, 0.75 * size_m, n_cells)
            heights = rng.uniform(-1.0, 1.0, (n_cells, n_cells)) * settings.grid_amplitude_m
            if settings.relief_m is not None:
                heights = self._scaled_to_relief(axis, heights, settings.relief_m, size_m)
            self._spline = RectBivariateSpline(axis, axis, heights, kx=3, ky=3)
            n_px = int(np.ceil(1.5 * size_m / LOOKUP_CELL_M)) + 1
            self._lookup_axis0 = -0.75 * size_m
            grid = self._lookup_axis0 + LOOKUP_CELL_M * np.arange(n_px)
            self._lookup = np.asarray(self._spline(grid, grid), dtype=np.float32)  # [north, east]

    @staticmethod
    def _scaled_to_relief(axis: np.ndarray, heights: np.ndarray, relief_m: float, size_m: float) -> np.ndarray:
        """Samples scaled so the interpolated surface spans ``relief_m`` peak to peak over the world
        (checked on a 5 m grid) with height 0 at the origin (home)."""
        spline = RectBivariateSpline(axis, axis, heights, kx=3, ky=3)
        check = np.linspace(-size_m / 2, size_m / 2, int(size_m / 5.0) + 1)
        surface = spline(check, check)
        span = float(surface.max() - surface.min())
        scaled = heights * (relief_m / span if span > 0 else 0.0)
        return scaled - float(spline.ev(0.0, 0.0)) * (relief_m / span if span > 0 else 0.0)

    @property
    def is_flat(self) -> bool:
        return self.settings.kind == "flat" or (
            self.settings.kind == "slope" and not self._slope.any()
        )

    def height_m(self, north_m: np.ndarray | float, east_m: np.ndarray | float) -> np.ndarray:
        """Ground height (m, up) at the given points; output has the broadcast shape of the inputs."""
        n = np.asarray(north_m, dtype=np.float64)
        e = np.asarray(east_m, dtype=np.float64)
        if self.settings.kind == "slope":
            return n * self._slope[0] + e * self._slope[1]
        if self._spline is not None:
            shape = np.broadcast(n, e).shape
            nb, eb = np.broadcast_to(n, shape).ravel(), np.broadcast_to(e, shape).ravel()
            return np.asarray(self._spline.ev(nb, eb)).reshape(shape)
        return np.zeros(np.broadcast(n, e).shape)

    def _height_lookup_m(self, north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
        """Bilinear heights from the precomputed raster (spline where a point falls outside it)."""
        if self._spline is None:
            return self.height_m(north_m, east_m)
        r = (np.asarray(north_m, dtype=np.float64) - self._lookup_axis0) / LOOKUP_CELL_M
        c = (np.asarray(east_m, dtype=np.float64) - self._lookup_axis0) / LOOKUP_CELL_M
        n = self._lookup.shape[0] - 1
        inside = (r >= 0) & (r < n) & (c >= 0) & (c < n)
        r0 = np.clip(np.floor(r), 0, n - 1).astype(np.intp)
        c0 = np.clip(np.floor(c), 0, n - 1).astype(np.intp)
        fr, fc = r - r0, c - c0
        g = self._lookup
        out = ((1 - fr) * ((1 - fc) * g[r0, c0] + fc * g[r0, c0 + 1])
               + fr * ((1 - fc) * g[r0 + 1, c0] + fc * g[r0 + 1, c0 + 1]))
        if not inside.all():
            out = np.where(inside, out, 0.0)
            out[~inside] = self.height_m(np.asarray(north_m)[~inside], np.asarray(east_m)[~inside])
        return np.asarray(out)

    def intersect(self, origin_ned_m: np.ndarray, rays_ned: np.ndarray, iterations: int = 4) -> np.ndarray:
        """Ground points hit by rays.

        ``origin_ned_m`` (3,) is the ray origin (camera position), ``rays_ned`` (N, 3) the ray
        directions in NED. Returns (N, 3) NED points; rays that do not point below the horizon
        get NaN. A plane is solved exactly, a height grid by a few fixed-point iterations.
        """
        o = np.asarray(origin_ned_m, dtype=np.float64)
        r = np.asarray(rays_ned, dtype=np.float64)
        down = r[:, 2]
        valid = down > 1e-6
        safe_down = np.where(valid, down, 1.0)
        if self.settings.kind == "slope":
            # plane: d = -(a n + b e)  ->  o_d + t r_d = -a (o_n + t r_n) - b (o_e + t r_e)
            a, b = self._slope
            num = -(o[2] + a * o[0] + b * o[1])
            den = r[:, 2] + a * r[:, 0] + b * r[:, 1]
            valid &= den > 1e-6
            t = num / np.where(valid, den, 1.0)
        else:
            t = (-o[2]) / safe_down  # flat ground at down = 0
            if self._spline is not None:
                for _ in range(iterations):
                    pts = o + t[:, None] * r
                    ground_down = -self._height_lookup_m(pts[:, 0], pts[:, 1])
                    t = (ground_down - o[2]) / safe_down
        valid &= t > 0
        pts = o + t[:, None] * r
        pts[~valid] = np.nan
        return pts
