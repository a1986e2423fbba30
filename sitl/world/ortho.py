"""Orthographic rasters of the static ground, precomputed once per world.

Raster pixel ``(col, row)`` covers the world point ``east = (col + 0.5) * res - size/2``,
``north = size/2 - (row + 0.5) * res`` (north up). Layers:

* ``albedo``: (H, W, 3) uint8, linear reflectance x 255 (grass, streets with markings,
  sidewalks, parking lots), at ``res`` and a half-resolution level for far views; ``luma``
  its luminance (for the event camera's sub-frames);
* ``material``: ground material ids (:mod:`sitl.world.appearance`) at ``2 res``;
* ``shadow``: 0..1 daytime shadow of buildings and trees at ``2 res``;
* ``lamps``: street-light irradiance pools (relative to daylight) at ``2 res``;
* ``temperature(tod)``: apparent ground temperature in degrees C at ``2 res`` (cached).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import cv2
import numpy as np

from sitl.world import appearance as ap
from sitl.world.clutter import SIDEWALK_M
from sitl.world.world import World

log = logging.getLogger(__name__)

MAX_RASTER_PX = 6000
SHIFT = 3
LUMA_WEIGHTS = np.array([0.2126, 0.7152, 0.0722], np.float32)
"""Rec. 709 luminance of linear RGB."""
SUN_ELEVATION_DEG = ap.ILLUMINATION["day"].sun_elevation_deg

GRASS_RGB = (0.085, 0.15, 0.055)
ASPHALT_RGB = (0.095, 0.095, 0.105)
LOT_RGB = (0.13, 0.13, 0.14)
CONCRETE_RGB = (0.34, 0.33, 0.31)
PAINT_RGB = (0.78, 0.78, 0.74)
SOIL_RGB = (0.24, 0.18, 0.12)


class OrthoRasters:
    """Static ground rasters of ``world`` at ``res_m`` metres per pixel (see module doc)."""

    def __init__(self, world: World, res_m: float) -> None:
        self.world = world
        # big worlds: coarsen so the base layer stays <= MAX_RASTER_PX square (memory)
        self.res_m = max(res_m, world.settings.size_m / MAX_RASTER_PX)
        if self.res_m > res_m:
            log.warning("world of %.0f m: ground rasters at %.2f m/px instead of %.2f (at most %d px square)",
                        world.settings.size_m, self.res_m, res_m, MAX_RASTER_PX)
        self.half_m = world.settings.size_m / 2
        self.size_px = int(np.ceil(world.settings.size_m / self.res_m))
        self.sun_azimuth_rad = float(np.random.default_rng([world.settings.seed, 7]).uniform(0, 2 * np.pi))
        rng = np.random.default_rng([world.settings.seed, 5])
        self.albedo, self.material = self._draw_ground(rng)
        self.albedo_half = cv2.resize(self.albedo, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
        self.luma = cv2.transform(self.albedo, LUMA_WEIGHTS[None, :])
        self.luma_half = cv2.transform(self.albedo_half, LUMA_WEIGHTS[None, :])
        self.shadow = self._draw_shadows(SUN_ELEVATION_DEG)
        self._shadows: dict[str, np.ndarray] = {"day": self.shadow}
        self.lamps = self._draw_lamps()
        self._temperature: dict[str, np.ndarray] = {}

    # ---- coordinates -------------------------------------------------------------------------
    def to_px(self, ne_m: np.ndarray, res_m: float | None = None) -> np.ndarray:
        """(N, 2) north/east metres -> (N, 2) float (col, row) of the raster with ``res_m``."""
        res = res_m or self.res_m
        ne = np.asarray(ne_m, dtype=np.float64)
        return np.stack([(ne[..., 1] + self.half_m) / res - 0.5, (self.half_m - ne[..., 0]) / res - 0.5], axis=-1)

    def _poly(self, ne_m: np.ndarray, res_m: float) -> np.ndarray:
        return np.round(self.to_px(ne_m, res_m) * (1 << SHIFT)).astype(np.int32)

    # ---- layers ------------------------------------------------------------------------------
    def _noise(self, rng: np.random.Generator, n: int, scale_px: int) -> np.ndarray:
        coarse = rng.normal(0, 1, (max(n // scale_px, 2), max(n // scale_px, 2))).astype(np.float32)
        return cv2.resize(coarse, (n, n), interpolation=cv2.INTER_CUBIC)

    def _draw_ground(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        n = self.size_px
        res, res2 = self.res_m, 2 * self.res_m
        n2 = int(np.ceil(n / 2))
        texture = 1.0 + 0.12 * self._noise(rng, n, 48) + 0.10 * self._noise(rng, n, 6)
        texture += rng.normal(0, 0.06, (n, n)).astype(np.float32)
        albedo = np.empty((n, n, 3), np.float32)
        albedo[:] = GRASS_RGB
        material = np.full((n2, n2), ap.GRASS, np.uint8)
        w = self.world
        streets = w.roads.streets

        def fill(poly: np.ndarray, rgb: tuple[float, float, float], mat: int) -> None:
            cv2.fillPoly(albedo, [self._poly(poly, res)], rgb, cv2.LINE_AA, SHIFT)
            cv2.fillPoly(material, [self._poly(poly, res2)], mat, cv2.LINE_8, SHIFT)

        def line(pts: np.ndarray, width_m: float, rgb: tuple[float, float, float], mat: int | None) -> None:
            cv2.polylines(albedo, [self._poly(pts, res)], False, rgb, max(round(width_m / res), 1),
                          cv2.LINE_AA, SHIFT)
            if mat is not None:
                cv2.polylines(material, [self._poly(pts, res2)], False, mat, max(round(width_m / res2), 1),
                              cv2.LINE_8, SHIFT)

        for park in w.clutter.parks:
            fill(park, (0.075, 0.16, 0.05), ap.GRASS)
        for street in streets:
            line(street.centre_ne_m, street.width_m + 2 * SIDEWALK_M, CONCRETE_RGB, ap.CONCRETE)
        for street in streets:
            line(street.centre_ne_m, street.width_m, ASPHALT_RGB, ap.ASPHALT)
        for lot in w.clutter.lots:
            fill(lot.footprint_ne_m, LOT_RGB, ap.LOT)
            for n_m, e_m, heading in lot.stalls:
                d = np.array([np.cos(heading), np.sin(heading)])
                r = np.array([-d[1], d[0]])
                c = np.array([n_m, e_m])
                for side in (-1.35, 1.35):
                    line(np.array([c + r * side - d * 2.75, c + r * side + d * 2.5]), 0.12, PAINT_RGB, None)
        for edge in w.roads.edges:
            self._markings(edge.centre_ne_m, edge.street.lanes_per_direction, edge.street.lane_width_m,
                           edge.street.carriageway_m, line)
        albedo *= texture[..., None]
        np.clip(albedo * 255.0, 0, 255, out=albedo)
        return albedo.astype(np.uint8), material

    def _markings(self, centre: np.ndarray, lanes: int, lane_w: float, carriage_m: float,
                  draw: Callable[[np.ndarray, float, tuple[float, float, float], int | None], None]) -> None:
        seg = np.diff(centre, axis=0)
        s_cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
        length = s_cum[-1]
        trim = 12.0
        if length < 3 * trim:
            return

        def point(s: np.ndarray) -> np.ndarray:
            return np.stack([np.interp(s, s_cum, centre[:, 0]), np.interp(s, s_cum, centre[:, 1])], axis=-1)

        def offset_line(s0: float, s1: float, off: float) -> np.ndarray:
            s = np.linspace(s0, s1, max(int((s1 - s0) / 4) + 2, 2))
            p = point(s)
            d = np.gradient(p, axis=0)
            d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
            return p + np.stack([-d[:, 1], d[:, 0]], axis=1) * off

        if lanes == 1:
            for s0 in np.arange(trim, length - trim, 9.0):
                draw(offset_line(s0, min(s0 + 4.0, length - trim), 0.0), 0.15, PAINT_RGB, ap.PAINT)
        else:
            for off in (-0.15, 0.15):
                draw(offset_line(trim, length - trim, off), 0.12, (0.7, 0.62, 0.3), ap.PAINT)
            for off in (-lane_w, lane_w):
                for s0 in np.arange(trim, length - trim, 12.0):
                    draw(offset_line(s0, min(s0 + 3.0, length - trim), off), 0.13, PAINT_RGB, ap.PAINT)
        for off in (-carriage_m / 2, carriage_m / 2):
            draw(offset_line(trim, length - trim, off), 0.12, PAINT_RGB, None)
        for s_end, sign in ((trim - 1.0, -1.0), (length - trim + 1.0, 1.0)):
            a = offset_line(s_end, s_end + 0.01, 0.0)[0]
            b = offset_line(s_end, s_end + 0.01, sign * carriage_m / 2)[0]
            draw(np.array([a, b]), 0.4, PAINT_RGB, ap.PAINT)

    def shadow_for(self, time_of_day: str) -> np.ndarray:
        """0..1 shadow of buildings and trees at ``2 res`` for the sun of ``time_of_day`` (cached;
        long at dusk, none at night: use with the illumination's ``shadow_strength``)."""
        if time_of_day not in self._shadows:
            self._shadows[time_of_day] = self._draw_shadows(ap.illumination(time_of_day).sun_elevation_deg)
        return self._shadows[time_of_day]

    def sun_away_ne(self) -> np.ndarray:
        """Unit north/east direction in which shadows fall (away from the sun's azimuth)."""
        return -np.array([np.cos(self.sun_azimuth_rad), np.sin(self.sun_azimuth_rad)])

    def _draw_shadows(self, elevation_deg: float) -> np.ndarray:
        res2 = 2 * self.res_m
        n2 = self.material.shape[0]
        shadow = np.zeros((n2, n2), np.float32)
        if elevation_deg >= 89.0:
            return shadow
        tan_el = np.tan(np.radians(elevation_deg))
        away = self.sun_away_ne()
        for box in self.world.clutter.boxes:
            if box.z0_m > 0.0:
                continue
            cast = box.footprint_ne_m + away * (box.z1_m / tan_el)
            hull = cv2.convexHull(self._poly(np.vstack([box.footprint_ne_m, cast]), res2))
            cv2.fillConvexPoly(shadow, hull, 1.0, cv2.LINE_AA, SHIFT)
        for tree in self.world.clutter.trees:
            c = np.array(tree.centre_ne_m) + away * (tree.height_m * 0.8 / tan_el)
            px = self.to_px(c[None], res2)[0]
            cv2.circle(shadow, (int(px[0] * 8), int(px[1] * 8)), int(tree.radius_m / res2 * 8), 0.85, -1,
                       cv2.LINE_AA, SHIFT)
        return np.asarray(cv2.GaussianBlur(shadow, (0, 0), 0.8), np.float32)

    def _draw_lamps(self) -> np.ndarray:
        res2 = 2 * self.res_m
        n2 = self.material.shape[0]
        lamps = np.zeros((n2, n2), np.float32)
        spacing = 38.0
        for edge in self.world.roads.edges:
            c = edge.centre_ne_m
            seg = np.diff(c, axis=0)
            s_cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
            for k, s in enumerate(np.arange(spacing / 2, s_cum[-1], spacing)):
                j = min(int(np.searchsorted(s_cum, s)) - 1, len(seg) - 1)
                d = seg[max(j, 0)] / max(np.linalg.norm(seg[max(j, 0)]), 1e-9)
                p = np.array([np.interp(s, s_cum, c[:, 0]), np.interp(s, s_cum, c[:, 1])])
                side = 1.0 if k % 2 else -1.0
                p = p + np.array([-d[1], d[0]]) * side * (edge.street.width_m / 2 - 1.0)
                px = self.to_px(p[None], res2)[0]
                cv2.circle(lamps, (int(px[0]), int(px[1])), 1, 1.0, -1)
        sigma_px = 6.0 / res2
        blurred = np.asarray(cv2.GaussianBlur(lamps, (0, 0), sigma_px), np.float32)
        return blurred * np.float32(0.16 / max(float(blurred.max()), 1e-9))

    def temperature(self, time_of_day: str) -> np.ndarray:
        """Apparent ground temperature (degrees C) at ``2 res``, cached per time of day."""
        if time_of_day not in self._temperature:
            lut = np.array(ap.GROUND_TEMP_C[ap.illumination(time_of_day).name], np.float32)
            temp = lut[np.minimum(self.material, len(lut) - 1)]
            rng = np.random.default_rng([self.world.settings.seed, 6])
            n2 = temp.shape[0]
            temp += 0.8 * self._noise(rng, n2, 30) + 0.25 * self._noise(rng, n2, 4)
            temp -= ap.SHADOW_COOLING_C[time_of_day] * self.shadow
            res2 = 2 * self.res_m
            blobs = np.zeros_like(temp)
            for patch in self.world.clutter.warm_patches:
                px = self.to_px(np.array(patch.centre_ne_m)[None], res2)[0]
                axes = (max(int(patch.radii_m[0] / res2), 1), max(int(patch.radii_m[1] / res2), 1))
                cv2.ellipse(blobs, (int(px[0]), int(px[1])), axes, patch.angle_deg, 0, 360, patch.delta_c, -1)
            temp += cv2.GaussianBlur(blobs, (0, 0), 1.5)
            self._temperature[time_of_day] = temp
        return self._temperature[time_of_day]
