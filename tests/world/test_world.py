"""World model: deterministic streets and traffic, vehicles on their lanes, terrain, settings errors."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from pydantic import ValidationError

from payload_app.geo.frames import ned_to_geodetic
from sitl.world.settings import RoadSettings, TerrainSettings, TrafficSettings, WorldSettings
from sitl.world.terrain import Terrain
from sitl.world.world import World
from tests.world.conftest import small_world_settings


@pytest.fixture(scope="module")
def world() -> World:
    return World(small_world_settings(seed=21, moving=30, parked=25, empty=False, horizon_s=240.0))


def _dense(points: np.ndarray, step_m: float = 0.5) -> np.ndarray:
    out = []
    for a, b in itertools.pairwise(points):
        n = max(int(np.linalg.norm(b - a) / step_m), 1)
        out.append(a + (b - a) * np.linspace(0, 1, n, endpoint=False)[:, None])
    return np.concatenate([*out, points[-1:]])


def test_same_seed_same_world() -> None:
    a = World(small_world_settings(seed=4, moving=10, parked=10, empty=False, horizon_s=120.0))
    b = World(small_world_settings(seed=4, moving=10, parked=10, empty=False, horizon_s=120.0))
    assert a.vehicles_at(37.3) == b.vehicles_at(37.3)
    assert len(a.clutter.boxes) == len(b.clutter.boxes) and len(a.clutter.boxes) > 0


def test_moving_vehicles_drive_in_lanes_at_road_speeds(world: World) -> None:
    centre = np.concatenate([_dense(s.centre_ne_m) for s in world.roads.streets])
    half_width = max(s.carriageway_m for s in world.roads.streets) / 2
    speeds, stopped = [], set()
    for t in np.arange(0.0, 200.0, 2.5):
        for pose in world.vehicles_at(float(t)):
            if pose.vehicle_id not in world.routes:
                continue
            d = np.min(np.hypot(centre[:, 0] - pose.north_m, centre[:, 1] - pose.east_m))
            assert d <= half_width + 0.5, f"vehicle {pose.vehicle_id} is {d:.1f} m from any street centre"
            speeds.append(pose.speed_m_s)
            if pose.speed_m_s == 0.0:
                stopped.add(pose.vehicle_id)
    assert max(speeds) <= 14.0 * 1.2 + 1e-6
    assert 6.0 < float(np.median(speeds)) < 15.0
    assert len(stopped) >= 3  # some wait at intersections


def test_parked_vehicles_stand_with_engine_off(world: World) -> None:
    parked = [p for p in world.vehicles_at(10.0) if p.vehicle_id in world.parked]
    assert len(parked) == 25
    assert all(p.speed_m_s == 0.0 and p.engine_off_s > 60.0 for p in parked)


def test_truth_positions_are_geodetic(world: World) -> None:
    truths = world.truth_at(12.0)
    assert len(truths) == len(world.vehicles)
    tr = truths[0]
    lat, lon, alt = ned_to_geodetic(np.array(tr.pos_ned_m), world.origin)
    assert (tr.lat_deg, tr.lon_deg, tr.alt_amsl_m) == pytest.approx((float(lat), float(lon), float(alt)))
    assert {t.kind for t in World(small_world_settings(moving=60, parked=0, horizon_s=30.0)).truth_at(0.0)} == {
        "car", "van", "truck", "bus"}


def test_sloped_terrain_heights_and_ray_hits() -> None:
    terrain = Terrain(TerrainSettings(kind="slope", slope_north_deg=3.0), 300.0, np.random.default_rng(0))
    assert float(terrain.height_m(100.0, 0.0)) == pytest.approx(100.0 * np.tan(np.radians(3.0)))
    rays = np.array([[0.0, 0.0, 1.0], [0.5, 0.2, 1.0], [0.0, 0.0, -1.0]])
    hits = terrain.intersect(np.array([0.0, 0.0, -100.0]), rays)
    assert hits[0, 2] == pytest.approx(0.0)
    assert hits[1, 2] == pytest.approx(-float(terrain.height_m(hits[1, 0], hits[1, 1])))
    assert np.isnan(hits[2]).all()  # looking up: no ground
    grid = Terrain(TerrainSettings(kind="grid", grid_amplitude_m=4.0), 300.0, np.random.default_rng(1))
    hit = grid.intersect(np.array([10.0, -20.0, -120.0]), np.array([[0.3, -0.1, 1.0]]))[0]
    assert hit[2] == pytest.approx(-float(grid.height_m(hit[0], hit[1])), abs=0.02)


def test_bad_settings_name_the_problem() -> None:
    with pytest.raises(ValidationError, match="tank"):
        TrafficSettings(mix={"car": 1.0, "tank": 1.0})
    with pytest.raises(ValidationError, match="cruise_speed_m_s"):
        TrafficSettings(cruise_speed_m_s=(10.0, 5.0))
    with pytest.raises(ValueError, match="fewer than 2 streets"):
        World(WorldSettings(size_m=100.0, roads=RoadSettings(block_m=400.0)))
    with pytest.raises(ValidationError, match="extra"):
        WorldSettings.model_validate({"sede": 1})


def test_vehicles_in_a_box_match_the_full_list(world: World) -> None:
    lo, hi = np.array([-60.0, -80.0]), np.array([40.0, 30.0])
    for t in (0.0, 33.3, 150.7, 239.0):
        expected = [p for p in world.vehicles_at(t) if lo[0] <= p.north_m <= hi[0] and lo[1] <= p.east_m <= hi[1]]
        assert world.vehicles_in(t, lo, hi) == expected
    route = next(iter(world.routes.values()))
    times = np.array([3.0, 77.7, 180.2])
    np.testing.assert_allclose(route.positions_at(times), [route.state_at(float(t))[:2] for t in times], atol=1e-9)


def test_vehicles_wait_at_stop_lines_and_queue() -> None:
    from sitl.world.traffic import STOP_LINE_BACK_M, StopQueues

    settings = small_world_settings(seed=8, moving=25, horizon_s=200.0)
    settings = settings.model_copy(update={"traffic": settings.traffic.model_copy(update={"stop_probability": 1.0})})
    world = World(settings)
    nodes = world.roads.nodes_ne_m
    waits = 0
    for t in np.arange(0.0, 180.0, 1.0):
        for p in world.vehicles_at(float(t)):
            if p.speed_m_s == 0.0:
                waits += 1
                gap = np.min(np.hypot(nodes[:, 0] - p.north_m, nodes[:, 1] - p.east_m))
                assert gap > STOP_LINE_BACK_M - 0.5, f"vehicle {p.vehicle_id} waits {gap:.1f} m from a node centre"
    assert waits > 50
    queues = StopQueues({})
    queues.add((1, 2, 0), 10.0, 15.0, 6.5)
    queues.add((1, 2, 0), 12.0, 17.0, 7.0)
    assert queues.ahead((1, 2, 0), 13.0) == (13.5, 17.0)
    assert queues.ahead((1, 2, 0), 16.0) == (7.0, 17.0)
    assert queues.ahead((2, 1, 0), 13.0) == (0.0, -np.inf)
