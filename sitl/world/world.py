"""The synthetic world: terrain, streets, static clutter and traffic, deterministic from a seed.

Local frame: NED metres of ``origin`` (the scenario's home); the world is the square
``|north|, |east| <= size_m / 2``. Sim time ``t_s`` is seconds since the scenario start.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from payload_app.geo.frames import GeoOrigin, ned_to_geodetic
from sitl.world.clutter import Clutter, build_clutter
from sitl.world.roads import RoadNetwork, build_road_network
from sitl.world.settings import WorldSettings
from sitl.world.terrain import Terrain
from sitl.world.traffic import Route, StopQueues, VehiclePose, kerbside_spots, plan_route
from sitl.world.vehicles import KINDS, VehicleSpec, random_vehicle

DEFAULT_ORIGIN = GeoOrigin(lat_deg=47.3977, lon_deg=8.5456, alt_amsl_m=488.0)
COARSE_DT_S = 1.0
COARSE_T0_S = -130.0


@dataclass(frozen=True)
class VehicleTruth:
    """True state of one vehicle at one sim time (centre of its footprint on the ground).

    ``pos_ned_m`` is in the local NED frame of the world origin; ``alt_amsl_m`` is the ground
    height under the vehicle above mean sea level; ``heading_deg`` clockwise from north in [0, 360).
    """

    vehicle_id: int
    kind: str
    pos_ned_m: tuple[float, float, float]
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    vel_ned_m_s: tuple[float, float, float]
    heading_deg: float
    length_m: float
    width_m: float
    moving: bool


@dataclass(frozen=True)
class _Parked:
    north_m: float
    east_m: float
    heading_rad: float
    age_at_t0_s: float


class World:
    """Everything in the scene. ``vehicles_at(t_s)`` and ``truth_at(t_s)`` work for any ``t_s``."""

    def __init__(self, settings: WorldSettings | None = None, origin: GeoOrigin = DEFAULT_ORIGIN) -> None:
        self.settings = settings or WorldSettings()
        self.origin = origin
        s = self.settings

        def rng(k: int) -> np.random.Generator:
            return np.random.default_rng([s.seed, k])

        self.terrain = Terrain(s.terrain, s.size_m, rng(1))
        self.roads: RoadNetwork = build_road_network(s.size_m, s.roads, rng(2))
        self.clutter: Clutter = build_clutter(self.roads, s.size_m, s.clutter, rng(3))
        self.vehicles: list[VehicleSpec] = []
        self.routes: dict[int, Route] = {}
        self.parked: dict[int, _Parked] = {}
        self._build_traffic(rng(4))
        self._coarse: np.ndarray | None = None
        """(moving vehicles, samples, 2) positions every COARSE_DT_S from COARSE_T0_S (lazy)."""

    def _build_traffic(self, rng: np.random.Generator) -> None:
        t = self.settings.traffic
        kinds = [k for k in KINDS if t.mix.get(k, 0.0) > 0]
        weights = np.array([t.mix[k] for k in kinds])
        weights /= weights.sum()
        queues = StopQueues({})
        for _ in range(t.moving):
            vid = len(self.vehicles)
            spec = random_vehicle(vid, kinds[int(rng.choice(len(kinds), p=weights))], rng)
            self.vehicles.append(spec)
            cruise = float(rng.uniform(*t.cruise_speed_m_s)) * (0.8 if spec.kind in ("truck", "bus") else 1.0)
            self.routes[vid] = plan_route(self.roads, t, rng, cruise, int(rng.integers(2)), spec.length_m, queues)
        stalls = np.concatenate([lot.stalls for lot in self.clutter.lots] or [np.zeros((0, 3))])
        stalls = stalls[rng.permutation(len(stalls))]
        kerb = kerbside_spots(self.roads, rng)
        n_lot = min(len(stalls), round(t.parked * 0.6))
        spots = [(row, True) for row in stalls[:n_lot]] + [(row, False) for row in kerb[: t.parked - n_lot]]
        small = [k for k in kinds if k in ("car", "van")] or kinds
        for row, in_lot in spots:
            vid = len(self.vehicles)
            pool = small if in_lot else kinds
            w = np.array([t.mix[k] for k in pool])
            spec = random_vehicle(vid, pool[int(rng.choice(len(pool), p=w / w.sum()))], rng)
            self.vehicles.append(spec)
            age = float(np.exp(rng.uniform(np.log(max(t.parked_age_s[0], 1.0)), np.log(max(t.parked_age_s[1], 1.0)))))
            heading = float(row[2]) + float(rng.normal(0, 0.04 if in_lot else 0.015))
            self.parked[vid] = _Parked(float(row[0]), float(row[1]), heading, age)

    def add_parked_vehicle(self, kind: str, north_m: float, east_m: float, heading_rad: float,
                           parked_for_s: float, paint_rgb: tuple[float, float, float] | None = None,
                           seed: int = 0) -> int:
        """Place one standing vehicle (engine off ``parked_for_s`` seconds at t = 0); returns its id.

        For scenarios and tests that need a target at a known spot. ``parked_for_s = 0`` keeps
        the engine running (a vehicle waiting with its engine on).
        """
        if parked_for_s < 0:
            raise ValueError(f"parked_for_s = {parked_for_s}: must be >= 0")
        half = self.settings.size_m / 2
        if not (abs(north_m) <= half and abs(east_m) <= half):
            raise ValueError(f"vehicle at ({north_m}, {east_m}) m is outside the world (|north|, |east| <= {half} m)")
        vid = len(self.vehicles)
        spec = random_vehicle(vid, kind, np.random.default_rng([self.settings.seed, 9, seed, vid]))
        if paint_rgb is not None:
            spec = replace(spec, paint_rgb=paint_rgb)
        self.vehicles.append(spec)
        self.parked[vid] = _Parked(float(north_m), float(east_m), float(heading_rad), float(parked_for_s))
        return vid

    def spec(self, vehicle_id: int) -> VehicleSpec:
        return self.vehicles[vehicle_id]

    def _moving_near(self, t_s: float, lo: np.ndarray, hi: np.ndarray) -> set[int]:
        """Ids of moving vehicles that may be inside the north/east box lo..hi at ``t_s``
        (from a 1 s position table: a vehicle moves < 20 m in half a second)."""
        if self._coarse is None:
            n = int((self.settings.traffic.horizon_s - COARSE_T0_S) / COARSE_DT_S) + 2
            times = COARSE_T0_S + COARSE_DT_S * np.arange(n)
            self._coarse = np.stack([r.positions_at(times) for r in self.routes.values()]).reshape(-1, n, 2)
        ids = np.array(list(self.routes), dtype=int)
        k = int(np.clip(np.rint((t_s - COARSE_T0_S) / COARSE_DT_S), 0, self._coarse.shape[1] - 1))
        near = self._coarse[:, k, :]
        margin = 20.0 if abs(t_s - (COARSE_T0_S + k * COARSE_DT_S)) <= COARSE_DT_S else np.inf
        inside = np.all((near >= lo - margin) & (near <= hi + margin), axis=1)
        return {int(i) for i in ids[inside]}

    def vehicles_in(self, t_s: float, lo_ne_m: np.ndarray, hi_ne_m: np.ndarray) -> list[VehiclePose]:
        """Poses at ``t_s`` of the vehicles whose centre is inside the north/east box lo..hi."""
        ids = self._moving_near(t_s, np.asarray(lo_ne_m), np.asarray(hi_ne_m)) if self.routes else set()
        ids |= {vid for vid, p in self.parked.items()
                if lo_ne_m[0] <= p.north_m <= hi_ne_m[0] and lo_ne_m[1] <= p.east_m <= hi_ne_m[1]}
        return [p for p in self.vehicles_at(t_s, ids)
                if lo_ne_m[0] <= p.north_m <= hi_ne_m[0] and lo_ne_m[1] <= p.east_m <= hi_ne_m[1]]

    def vehicles_at(self, t_s: float, vehicle_ids: set[int] | None = None) -> list[VehiclePose]:
        """Pose of every vehicle (or of those in ``vehicle_ids``) at sim time ``t_s``, moving ones
        first, then parked."""
        poses = []
        for vid, route in self.routes.items():
            if vehicle_ids is not None and vid not in vehicle_ids:
                continue
            n, e, h, v = route.state_at(t_s)
            poses.append(VehiclePose(vid, n, e, h, v, 0.0))
        for vid, p in self.parked.items():
            if vehicle_ids is not None and vid not in vehicle_ids:
                continue
            engine_off = 0.0 if p.age_at_t0_s == 0.0 else max(p.age_at_t0_s + t_s, 1e-3)
            poses.append(VehiclePose(vid, p.north_m, p.east_m, p.heading_rad, 0.0, engine_off))
        return poses

    def ground_down_m(self, north_m: np.ndarray | float, east_m: np.ndarray | float) -> np.ndarray:
        """NED down coordinate of the ground at the given points."""
        return -self.terrain.height_m(north_m, east_m)

    def truth_at(self, t_s: float, vehicle_ids: set[int] | None = None) -> list[VehicleTruth]:
        """True position (local NED and lat/lon/alt AMSL) and velocity of every vehicle at ``t_s``
        (or of those in ``vehicle_ids``)."""
        poses = self.vehicles_at(t_s, vehicle_ids)
        if not poses:
            return []
        n = np.array([p.north_m for p in poses])
        e = np.array([p.east_m for p in poses])
        d = self.ground_down_m(n, e)
        lat, lon, alt = ned_to_geodetic(np.stack([n, e, d], axis=1), self.origin)
        out = []
        for i, p in enumerate(poses):
            spec = self.vehicles[p.vehicle_id]
            vel = (p.speed_m_s * np.cos(p.heading_rad), p.speed_m_s * np.sin(p.heading_rad), 0.0)
            out.append(VehicleTruth(
                p.vehicle_id, spec.kind, (float(n[i]), float(e[i]), float(d[i])),
                float(lat[i]), float(lon[i]), float(alt[i]), (float(vel[0]), float(vel[1]), 0.0),
                float(np.degrees(p.heading_rad) % 360.0), spec.length_m, spec.width_m, p.moving,
            ))
        return out
