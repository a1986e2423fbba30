"""The 3-D solids of the scene for one time of day: extruded polygons ("prisms").

A :class:`Solid` is a convex footprint extruded between two heights, in local NED metres
(vertices: bottom ring then top ring), with a linear RGB reflectance and an apparent temperature
for its top and its sides, and the vehicle id it belongs to (-1 for static clutter). Static
solids (buildings, roof units, hot boxes, pipes, trees) are built once per time of day; vehicle
solids are built from the vehicle poses of each render pass.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property
from itertools import pairwise

import cv2
import numpy as np

from sitl.world import appearance as ap
from sitl.world.traffic import VehiclePose
from sitl.world.vehicles import Part, VehicleSpec
from sitl.world.world import World


@dataclass(frozen=True, eq=False)
class Solid:
    """A convex prism: ``verts_ned_m`` (2K, 3), bottom ring then top ring (counter-clockwise or not)."""

    verts_ned_m: np.ndarray
    top_rgb: tuple[float, float, float]
    side_rgb: tuple[float, float, float]
    top_temp_c: float
    side_temp_c: float
    emissive: bool = False
    """Lamps: radiance independent of the scene light."""
    mirror_normal_ned: tuple[float, float, float] | None = None
    """Glass: unit normal (NED, pointing up) of the specular top face; the sun glints off it
    where the mirrored sun direction meets the camera."""

    @cached_property
    def top_luma(self) -> float:
        return luma(self.top_rgb)

    @cached_property
    def side_luma(self) -> float:
        return luma(self.side_rgb)


def luma(rgb: tuple[float, float, float]) -> float:
    """Rec. 709 luminance of a linear RGB triple."""
    return 0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2]


@dataclass(frozen=True, eq=False)
class SceneObject:
    """Solids drawn together, in order; ``label`` is the vehicle id (-1 for static clutter).

    ``verts_ned_m`` holds all solids' vertices concatenated and ``offsets`` where each solid's
    start (so a whole object is projected, or moved, with one array operation).
    """

    centre_ned_m: np.ndarray
    solids: tuple[Solid, ...]
    label: int = -1
    verts_ned_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    offsets: np.ndarray = field(default_factory=lambda: np.zeros(1, int))
    shadow_ned_m: np.ndarray | None = None
    """The convex ground polygon (K, 3) NED of the object's sun shadow, once cast
    (:func:`with_sun_shadows`); it moves with the object."""

    @classmethod
    def of(cls, centre_ned_m: np.ndarray, solids: tuple[Solid, ...], label: int = -1) -> SceneObject:
        verts = np.concatenate([s.verts_ned_m for s in solids]) if solids else np.zeros((0, 3))
        offsets = np.cumsum([0] + [len(s.verts_ned_m) for s in solids])
        return cls(centre_ned_m, solids, label, verts, offsets)

    def moved(self, d_ned_m: np.ndarray) -> SceneObject:
        """The same object displaced by ``d_ned_m`` (3,) metres (solid vertices keep their old place;
        only ``verts_ned_m`` and the centre move, which is what the rasterizer draws)."""
        shadow = None if self.shadow_ned_m is None else self.shadow_ned_m + d_ned_m
        return SceneObject(self.centre_ned_m + d_ned_m, self.solids, self.label, self.verts_ned_m + d_ned_m,
                           self.offsets, shadow)


def with_sun_shadows(objects: list[SceneObject], away_ne: np.ndarray, sun_elevation_deg: float) -> list[SceneObject]:
    """``objects`` with their :attr:`SceneObject.shadow_ned_m` cast by the sun (objects without
    vertices are returned as they are).

    Each vertex at height z over the object's ground (its lowest point) drops
    ``z / tan(elevation)`` along ``away_ne`` (unit north/east, away from the sun) onto the ground
    plane under the object; the shadow is the convex hull of the dropped vertices and the
    footprint (the top rings' outlines: a prism's bottom and top rings share theirs).
    """
    solid = [o for o in objects if len(o.verts_ned_m)]
    if not solid:
        return list(objects)
    inv_tan = 1.0 / np.tan(np.radians(sun_elevation_deg))
    v = np.concatenate([o.verts_ned_m for o in solid])
    sizes = np.array([len(o.verts_ned_m) for o in solid])
    starts = np.cumsum(sizes) - sizes
    ground = np.repeat(np.maximum.reduceat(v[:, 2], starts), sizes)
    solid_sizes = np.concatenate([np.diff(o.offsets) for o in solid])
    within = np.arange(len(v)) - np.repeat(np.cumsum(solid_sizes) - solid_sizes, solid_sizes)
    top = within >= np.repeat(solid_sizes // 2, solid_sizes)
    cast = v[:, :2] + away_ne[None, :] * ((ground - v[:, 2]) * inv_tan)[:, None]
    points = np.concatenate([v[:, :2], cast], axis=1).astype(np.float32)  # (N, 4): footprint NE, cast NE
    shadows: dict[int, np.ndarray] = {}
    for o, a, b, g in zip(solid, starts.tolist(), (starts + sizes).tolist(), ground[starts].tolist(), strict=True):
        ne = np.concatenate([points[a:b][top[a:b], :2], points[a:b, 2:]])
        hull = cv2.convexHull(ne)[:, 0, :].astype(np.float64)
        shadows[id(o)] = np.column_stack([hull, np.full(len(hull), g)])
    return [replace(o, shadow_ned_m=shadows[id(o)]) if id(o) in shadows else o for o in objects]


@dataclass(frozen=True, eq=False)
class LightPool:
    """Additive ground illumination (headlight beam): a convex polygon (K, 3) NED and its irradiance."""

    polygon_ned_m: np.ndarray
    irradiance: float

    def moved(self, d_ned_m: np.ndarray) -> LightPool:
        return LightPool(self.polygon_ned_m + d_ned_m, self.irradiance)


def prism(footprint_ne_m: np.ndarray, ground_down_m: float, z0_m: float, z1_m: float) -> np.ndarray:
    """(2K, 3) NED vertices of ``footprint_ne_m`` (K, 2) extruded from z0 to z1 metres above ground."""
    k = len(footprint_ne_m)
    out = np.empty((2 * k, 3))
    out[:k, :2] = footprint_ne_m
    out[k:, :2] = footprint_ne_m
    out[:k, 2] = ground_down_m - z0_m
    out[k:, 2] = ground_down_m - z1_m
    return out


def _octagon(centre: tuple[float, float], radius: float) -> np.ndarray:
    a = np.arange(8) * np.pi / 4 + np.pi / 8
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)], axis=1)


def _part_outline(part: Part) -> np.ndarray:
    """Footprint of a part in the vehicle frame (x forward, y right), chamfered corners."""
    x0, x1, hw, c = part.x0, part.x1, part.half_width, part.chamfer_m
    c = min(c, 0.45 * (x1 - x0), 0.45 * hw)
    if c <= 0:
        return np.array([[x1, -hw], [x1, hw], [x0, hw], [x0, -hw]])
    return np.array([
        [x1, -hw + c], [x1, hw - c], [x1 - c, hw], [x0 + c, hw],
        [x0, hw - c], [x0, -hw + c], [x0 + c, -hw], [x1 - c, -hw],
    ])


def to_world(local_xy: np.ndarray, pose: VehiclePose) -> np.ndarray:
    """Vehicle-frame (x forward, y right) metres -> world north/east metres."""
    c, s = np.cos(pose.heading_rad), np.sin(pose.heading_rad)
    x, y = local_xy[:, 0], local_xy[:, 1]
    return np.stack([pose.north_m + c * x - s * y, pose.east_m + s * x + c * y], axis=1)


def static_objects(world: World, time_of_day: str) -> list[SceneObject]:
    """Buildings with their roof units, hot clutter and trees, with temperatures for ``time_of_day``."""
    rng = np.random.default_rng([world.settings.seed, 8])
    objects: list[SceneObject] = []
    for box in world.clutter.boxes:
        centre = box.footprint_ne_m.mean(axis=0)
        ground = float(world.ground_down_m(centre[0], centre[1]))
        if box.material == "building":
            top_t, side_t = ap.building_temp_c(time_of_day, box.roof_dark)
        else:
            top_t = side_t = ap.clutter_temp_c(box.material, time_of_day, float(rng.random()))
        solid = Solid(prism(box.footprint_ne_m, ground, box.z0_m, box.z1_m), box.top_rgb, box.side_rgb, top_t, side_t)
        if box.material == "unit" and objects:
            # roof units ride on the building drawn just before them
            last = objects[-1]
            objects[-1] = SceneObject.of(last.centre_ned_m, (*last.solids, solid))
            continue
        objects.append(SceneObject.of(np.array([centre[0], centre[1], ground - 0.5 * box.z1_m]), (solid,)))
    tree_t = ap.tree_temp_c(time_of_day)
    for tree in world.clutter.trees:
        ground = float(world.ground_down_m(*tree.centre_ne_m))
        low = _octagon(tree.centre_ne_m, tree.radius_m)
        top = _octagon(tree.centre_ne_m, tree.radius_m * 0.6)
        side_rgb = (tree.rgb[0] * 0.7, tree.rgb[1] * 0.7, tree.rgb[2] * 0.7)
        objects.append(SceneObject.of(
            np.array([*tree.centre_ne_m, ground - 0.7 * tree.height_m]),
            (
                Solid(prism(low, ground, 0.45 * tree.height_m, 0.85 * tree.height_m), tree.rgb, side_rgb,
                      tree_t, tree_t - 0.5),
                Solid(prism(top, ground, 0.85 * tree.height_m, tree.height_m), tree.rgb, tree.rgb, tree_t, tree_t),
            ),
        ))
    return objects


HEADLIGHT_RGB = (1.0, 0.95, 0.85)
WINDSCREEN_RAKE_DEG = 30.0
TAILLIGHT_RGB = (0.9, 0.04, 0.02)


@dataclass(frozen=True, eq=False)
class _VehicleTemplate:
    """Per-vehicle constants: part outlines in the vehicle frame and their colours."""

    outlines: tuple[np.ndarray, ...]
    stacked: np.ndarray
    """All outlines concatenated (transformed to the world in one go)."""
    splits: np.ndarray
    top_rgb: tuple[tuple[float, float, float], ...]
    side_rgb: tuple[tuple[float, float, float], ...]


_TEMPLATES: dict[VehicleSpec, _VehicleTemplate] = {}
"""Keyed by the (frozen, value-hashed) spec itself, so equal specs share and no stale entry can match."""


def _template(spec: VehicleSpec) -> _VehicleTemplate:
    key = spec
    tpl = _TEMPLATES.get(key)
    if tpl is None:
        outlines = tuple(_part_outline(p) for p in spec.parts)
        tpl = _VehicleTemplate(
            outlines,
            np.concatenate(outlines),
            np.cumsum([len(o) for o in outlines])[:-1],
            tuple(p.top_rgb or spec.paint_rgb for p in spec.parts),
            tuple(p.side_rgb or (0.75 * spec.paint_rgb[0], 0.75 * spec.paint_rgb[1], 0.75 * spec.paint_rgb[2])
                  for p in spec.parts),
        )
        if len(_TEMPLATES) > 20000:
            _TEMPLATES.clear()
        _TEMPLATES[key] = tpl
    return tpl


def part_temps_c(spec: VehicleSpec, time_of_day: str, engine_off_s: float) -> list[tuple[float, float]]:
    """(top, side) apparent temperature of each part of ``spec``."""
    out = []
    for part in spec.parts:
        top = ap.vehicle_part_temp_c(part.role, time_of_day, spec.paint_rgb, engine_off_s)
        side_role = part.role if part.role == "exhaust" or (spec.kind == "truck" and part.role == "engine") else (
            "body" if part.role == "engine" else part.role)
        side = ap.vehicle_part_temp_c(side_role, time_of_day, spec.paint_rgb, engine_off_s)
        if side_role == "body":  # the lower sides carry the wheels: warm tyres and brakes
            side += ap.tyre_heat_c(engine_off_s)
        out.append((top, side))
    return out


def vehicle_object(spec: VehicleSpec, pose: VehiclePose, ground_down_m: float, time_of_day: str,
                   lamps: float) -> tuple[SceneObject, list[LightPool]]:
    """The solids of one vehicle at ``pose`` (and its headlight beam when lamps are on)."""
    tpl = _template(spec)
    temps = part_temps_c(spec, time_of_day, pose.engine_off_s)
    solids = []
    world_pts = to_world(tpl.stacked, pose)
    bounds = [0, *tpl.splits.tolist(), len(world_pts)]
    footprints = [world_pts[a:b] for a, b in pairwise(bounds)]  # np.split, cheaper
    for part, footprint, top, side, (t_top, t_side) in zip(spec.parts, footprints, tpl.top_rgb, tpl.side_rgb, temps,
                                                           strict=True):
        normal = None
        if part.role == "glass":  # windscreen and rear window raked ~30 deg: normal tilted forward
            tilt = np.radians(WINDSCREEN_RAKE_DEG)
            normal = (float(np.cos(pose.heading_rad) * np.sin(tilt)), float(np.sin(pose.heading_rad) * np.sin(tilt)),
                      float(-np.cos(tilt)))
        solids.append(Solid(prism(footprint, ground_down_m, part.z0, part.z1), top, side, t_top, t_side,
                            mirror_normal_ned=normal))
    pools: list[LightPool] = []
    if lamps > 0 and pose.engine_off_s <= 0:
        hl, hw = spec.length_m / 2, spec.width_m / 2
        lamp_rows = ((hl - 0.02, hl + 0.12, HEADLIGHT_RGB, 6.0), (-hl - 0.12, -hl + 0.02, TAILLIGHT_RGB, 2.5))
        for x0, x1, rgb, gain in lamp_rows:
            for y in (-(hw - 0.3), hw - 0.3):
                lamp = np.array([[x1, y - 0.18], [x1, y + 0.18], [x0, y + 0.18], [x0, y - 0.18]])
                ne = to_world(lamp, pose)
                colour = (rgb[0] * gain * lamps, rgb[1] * gain * lamps, rgb[2] * gain * lamps)
                solids.append(Solid(prism(ne, ground_down_m, 0.55, 0.8), colour, colour, 30.0, 30.0, emissive=True))
        beam = np.array([[hl + 0.5, -0.9], [hl + 0.5, 0.9], [hl + 16.0, 4.0], [hl + 16.0, -4.0]])
        ne = to_world(beam, pose)
        pools.append(LightPool(np.column_stack([ne, np.full(4, ground_down_m)]), 0.06 * lamps))
    centre = np.array([pose.north_m, pose.east_m, ground_down_m - 0.5 * spec.height_m])
    return SceneObject.of(centre, tuple(solids), spec.vehicle_id), pools
