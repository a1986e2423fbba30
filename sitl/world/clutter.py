"""Static clutter: buildings with flat roofs, roof units, trees, parking lots, hot objects.

Placed block by block between the streets, deterministically from the world's random generator.
A 1 m occupancy grid keeps objects off the streets and off each other. Footprints are (4, 2)
arrays of (north_m, east_m) corners in the world's local frame; heights are metres above ground.
Hot objects (roof units, pipes, generator boxes, warm pavement patches) are thermal
false-positive bait: roughly vehicle-sized, warm, but not vehicles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from sitl.world.roads import RoadNetwork
from sitl.world.settings import ClutterSettings

SIDEWALK_M = 3.0
ROOF_RGB = ((0.35, 0.35, 0.36), (0.55, 0.53, 0.50), (0.75, 0.75, 0.73), (0.42, 0.30, 0.26), (0.20, 0.21, 0.23))


@dataclass(frozen=True)
class Box:
    """A solid box on the ground or on a roof: footprint corners (4, 2), z from ``z0_m`` to ``z1_m``.

    ``material`` selects the thermal behaviour (``building``, ``unit``, ``pipe``, ``hotbox``).
    """

    footprint_ne_m: np.ndarray
    z0_m: float
    z1_m: float
    top_rgb: tuple[float, float, float]
    side_rgb: tuple[float, float, float]
    material: str
    roof_dark: bool = False


@dataclass(frozen=True)
class Tree:
    centre_ne_m: tuple[float, float]
    radius_m: float
    height_m: float
    rgb: tuple[float, float, float]


@dataclass(frozen=True)
class ParkingLot:
    footprint_ne_m: np.ndarray
    stalls: np.ndarray
    """(M, 3): north_m, east_m, heading_rad of each stall centre."""


@dataclass(frozen=True)
class WarmPatch:
    centre_ne_m: tuple[float, float]
    radii_m: tuple[float, float]
    angle_deg: float
    delta_c: float


@dataclass
class Clutter:
    boxes: list[Box] = field(default_factory=list)
    trees: list[Tree] = field(default_factory=list)
    lots: list[ParkingLot] = field(default_factory=list)
    parks: list[np.ndarray] = field(default_factory=list)
    warm_patches: list[WarmPatch] = field(default_factory=list)


def rect(centre_n: float, centre_e: float, half_n: float, half_e: float, angle_rad: float = 0.0) -> np.ndarray:
    """(4, 2) corners of a rectangle (north/east half sizes) rotated by ``angle_rad`` (clockwise)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    local = np.array([[half_n, half_e], [half_n, -half_e], [-half_n, -half_e], [-half_n, half_e]])
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([centre_n, centre_e])


class _Occupancy:
    """1 m grid of taken ground (streets, buildings, lots)."""

    def __init__(self, size_m: float) -> None:
        self.half = size_m / 2
        self.grid = np.zeros((int(size_m) + 1, int(size_m) + 1), np.uint8)

    def _px(self, poly_ne: np.ndarray) -> np.ndarray:
        return np.stack([poly_ne[:, 1] + self.half, self.half - poly_ne[:, 0]], axis=1).round().astype(np.int32)

    def mark(self, poly_ne: np.ndarray) -> None:
        cv2.fillPoly(self.grid, [self._px(poly_ne)], 1)

    def mark_line(self, line_ne: np.ndarray, width_m: float) -> None:
        cv2.polylines(self.grid, [self._px(line_ne)], False, 1, thickness=max(round(width_m), 1))

    def free(self, poly_ne: np.ndarray) -> bool:
        """True when the polygon lies inside the grid on no taken cell."""
        px = self._px(poly_ne)
        c0, r0 = px.min(axis=0)
        c1, r1 = px.max(axis=0) + 1
        if c0 < 0 or r0 < 0 or c1 > self.grid.shape[1] or r1 > self.grid.shape[0]:
            return False
        mask = np.zeros((r1 - r0, c1 - c0), np.uint8)
        cv2.fillPoly(mask, [px - [c0, r0]], 1)
        inside = mask.astype(bool)
        return bool(inside.any()) and not bool(self.grid[r0:r1, c0:c1][inside].any())


def _blocks(network: RoadNetwork, size_m: float) -> list[tuple[float, float, float, float]]:
    half = size_m / 2
    rows = np.concatenate([[-half], network.grid_north_m, [half]])
    cols = np.concatenate([[-half], network.grid_east_m, [half]])
    wr = np.concatenate([[0.0], network.grid_widths[0], [0.0]])
    wc = np.concatenate([[0.0], network.grid_widths[1], [0.0]])
    out = []
    for i in range(len(rows) - 1):
        for j in range(len(cols) - 1):
            n0 = rows[i] + wr[i] / 2 + SIDEWALK_M
            n1 = rows[i + 1] - wr[i + 1] / 2 - SIDEWALK_M
            e0 = cols[j] + wc[j] / 2 + SIDEWALK_M
            e1 = cols[j + 1] - wc[j + 1] / 2 - SIDEWALK_M
            if n1 - n0 > 12 and e1 - e0 > 12:
                out.append((n0, n1, e0, e1))
    return out


def _buildings(block: tuple[float, float, float, float], s: ClutterSettings, occ: _Occupancy,
               rng: np.random.Generator, out: Clutter) -> None:
    n0, n1, e0, e1 = block
    n_lots = max(1, int((n1 - n0) // rng.uniform(30, 55)))
    e_lots = max(1, int((e1 - e0) // rng.uniform(30, 55)))
    dn, de = (n1 - n0) / n_lots, (e1 - e0) / e_lots
    for a in range(n_lots):
        for b in range(e_lots):
            if rng.random() > s.building_fill:
                continue
            inset_n, inset_e = rng.uniform(2.5, 0.25 * dn), rng.uniform(2.5, 0.25 * de)
            cn, ce = n0 + (a + 0.5) * dn, e0 + (b + 0.5) * de
            hn, he = dn / 2 - inset_n, de / 2 - inset_e
            if hn < 4 or he < 4:
                continue
            poly = rect(cn, ce, hn, he, float(rng.normal(0, 0.03)))
            if not occ.free(poly):
                continue
            occ.mark(poly)
            height = float(rng.choice([rng.uniform(4, 9), rng.uniform(9, 25)], p=[0.6, 0.4]))
            roof = ROOF_RGB[int(rng.integers(len(ROOF_RGB)))]
            wall = tuple(float(np.clip(c * 0.8 + 0.12, 0, 1)) for c in roof)
            out.boxes.append(Box(poly, 0.0, height, roof, wall, "building", roof_dark=float(np.mean(roof)) < 0.4))  # type: ignore[arg-type]
            for _ in range(rng.poisson(s.roof_units_per_building)):
                un, ue = rng.uniform(-0.7, 0.7) * (hn - 2), rng.uniform(-0.7, 0.7) * (he - 2)
                uhn, uhe = rng.uniform(0.8, 2.2), rng.uniform(0.6, 1.5)
                unit = rect(cn + un, ce + ue, uhn, uhe)
                grey = float(rng.uniform(0.45, 0.7))
                out.boxes.append(Box(unit, height, height + float(rng.uniform(0.8, 1.6)), (grey, grey, grey),
                                     (grey * 0.8, grey * 0.8, grey * 0.8), "unit"))


def _parking_lot(block: tuple[float, float, float, float], occ: _Occupancy, out: Clutter) -> None:
    n0, n1, e0, e1 = block
    poly = rect((n0 + n1) / 2, (e0 + e1) / 2, (n1 - n0) / 2 - 1, (e1 - e0) / 2 - 1)
    if not occ.free(poly):
        return
    occ.mark(poly)
    stalls = []
    row_pitch, stall_w = 16.0, 2.7
    n = n0 + 4.0
    while n + 5.5 < n1 - 1:
        for e in np.arange(e0 + 3.0, e1 - 3.0, stall_w):
            stalls.append((n + 2.75, e + stall_w / 2, 0.0))
            if n + 11 < n1 - 1:
                stalls.append((n + 8.25, e + stall_w / 2, np.pi))
        n += row_pitch
    out.lots.append(ParkingLot(poly, np.array(stalls).reshape(-1, 3)))


def _trees(block: tuple[float, float, float, float], count: int, occ: _Occupancy,
           rng: np.random.Generator, out: Clutter) -> None:
    n0, n1, e0, e1 = block
    for _ in range(count):
        r = float(rng.uniform(1.8, 4.5))
        cn, ce = float(rng.uniform(n0 + r, n1 - r)), float(rng.uniform(e0 + r, e1 - r))
        if not occ.free(rect(cn, ce, r * 0.7, r * 0.7)):
            continue
        g = float(rng.uniform(0.7, 1.0))
        out.trees.append(Tree((cn, ce), r, float(rng.uniform(5, 13)), (0.10 * g, 0.22 * g, 0.08 * g)))


def build_clutter(network: RoadNetwork, size_m: float, s: ClutterSettings, rng: np.random.Generator) -> Clutter:
    """All static objects of the world (deterministic given ``rng``)."""
    occ = _Occupancy(size_m)
    for street in network.streets:
        occ.mark_line(street.centre_ne_m, street.width_m + (2 * SIDEWALK_M if street.kind == "curved" else 0))
    out = Clutter()
    blocks = _blocks(network, size_m)
    for block in blocks:
        u = rng.random()
        if u < s.park_fraction:
            n0, n1, e0, e1 = block
            out.parks.append(rect((n0 + n1) / 2, (e0 + e1) / 2, (n1 - n0) / 2, (e1 - e0) / 2))
            _trees(block, int(rng.poisson(s.trees_per_block * 4)), occ, rng, out)
        elif u < s.park_fraction + s.parking_lot_fraction:
            _parking_lot(block, occ, out)
        else:
            _buildings(block, s, occ, rng, out)
            _trees(block, int(rng.poisson(s.trees_per_block)), occ, rng, out)
    half = size_m / 2
    for _ in range(s.hot_boxes):
        hn, he = rng.uniform(0.8, 2.2), rng.uniform(0.6, 1.3)
        cn, ce = rng.uniform(-half, half, 2)
        poly = rect(float(cn), float(ce), float(hn), float(he), float(rng.uniform(0, np.pi)))
        if occ.free(poly):
            occ.mark(poly)
            g = float(rng.uniform(0.3, 0.6))
            rgb = (g * 0.8, g, g * 0.8) if rng.random() < 0.5 else (g, g, g)
            out.boxes.append(Box(poly, 0.0, float(rng.uniform(1.0, 2.2)), rgb, (g * 0.7, g * 0.7, g * 0.7), "hotbox"))
    for _ in range(s.pipes):
        length, width = rng.uniform(8, 40), rng.uniform(0.4, 0.9)
        cn, ce = rng.uniform(-half, half, 2)
        poly = rect(float(cn), float(ce), float(length / 2), float(width / 2), float(rng.choice([0.0, np.pi / 2])))
        if occ.free(poly):
            out.boxes.append(Box(poly, 0.2, 0.2 + float(width), (0.5, 0.5, 0.48), (0.4, 0.4, 0.38), "pipe"))
    for _ in range(s.warm_patches):
        cn, ce = rng.uniform(-half, half, 2)
        radii = (float(rng.uniform(1.0, 4.0)), float(rng.uniform(0.8, 2.5)))
        out.warm_patches.append(WarmPatch((float(cn), float(ce)), radii, float(rng.uniform(0, 180)),
                                          float(rng.uniform(5, 15))))
    return out
