"""The simulator's truth: the TRUE camera and exposure, complete truth per frame (visible or not),
truth_errors.json, the exported DEM, and the error-budget benchmark."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from payload_app.geo.camera import CameraIntrinsics, CameraModel, CameraMount
from payload_app.geo.dem import DemGrid
from payload_app.geo.settings import GeoSettings
from sitl.autopilot.errors import TelemetryErrors
from sitl.autopilot.trajectory import Trajectory
from sitl.error_budget import budget_row
from sitl.run_truth import TRUTH_MARGIN_M, TruthRecordingScene, truth_errors, write_truth_errors, write_truth_geojson
from sitl.scenario import ErrorSettings, MissionSettings, Scenario, SurveySettings
from sitl.world.dem import write_dem
from sitl.world.renderer import Renderer
from sitl.world.settings import LiveSettings
from sitl.world.true_camera import ExposureLatency, true_camera
from sitl.world.world import World
from tests.world.conftest import small_world_settings

T0_NS = 5_000_000_000
NADIR = CameraModel(CameraIntrinsics.from_hfov(60.0), CameraMount(pitch_deg=-90.0))
FIELD_LIKE = ErrorSettings(mount_misalignment_deg=(0.4, -0.6, 0.5), exposure_latency_ms=20.0, exposure_jitter_ms=3.0,
                           focal_error=0.01, principal_point_error_px=(2.0, -2.0), terrain_relief_m=4.0)


def _sim_time(t_mono_ns: int) -> float:
    return 20.0 + (t_mono_ns - T0_NS) / 1e9


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    survey = SurveySettings(centre_north_m=0.0, centre_east_m=0.0, length_m=120.0, width_m=0.0, alt_agl_m=80.0)
    return Scenario(world=small_world_settings(seed=2, moving=20, parked=40, horizon_s=120.0),
                    mission=MissionSettings(start_alt_agl_m=80.0, takeoff_alt_agl_m=80.0, survey=survey),
                    errors=FIELD_LIKE)


def test_true_camera_carries_the_calibration_errors() -> None:
    cam = true_camera(NADIR, FIELD_LIKE, LiveSettings(misalignment_yaw_deg=0.1))
    k, k0 = cam.intrinsics, NADIR.intrinsics
    assert k.fx_px == pytest.approx(1.01 * k0.fx_px) and k.fy_px == pytest.approx(1.01 * k0.fy_px)
    assert (k.cx_px - k0.cx_px, k.cy_px - k0.cy_px) == pytest.approx((2.0, -2.0))
    m = cam.mount
    assert (m.boresight_roll_deg, m.boresight_pitch_deg, m.boresight_yaw_deg) == pytest.approx((0.4, -0.6, 0.6))
    # the ground point straight below now appears off the principal point by the pitch misalignment
    uv, _ = cam.project_ned(np.array([[0.0, 0.0, 0.0]]), (0.0, 0.0, -100.0), (1.0, 0.0, 0.0, 0.0))
    uv0, _ = NADIR.project_ned(np.array([[0.0, 0.0, 0.0]]), (0.0, 0.0, -100.0), (1.0, 0.0, 0.0, 0.0))
    assert np.linalg.norm(uv - uv0) > 3.0


def test_exposure_latency_is_seeded_per_trigger() -> None:
    lat = ExposureLatency(FIELD_LIKE, LiveSettings(latency_ms=5.0), seed=1)
    draws = np.array([lat.latency_ms(T0_NS + k * 33_000_000) for k in range(3000)])
    assert draws.mean() == pytest.approx(25.0, abs=0.2) and draws.std() == pytest.approx(3.0, rel=0.1)
    assert lat.latency_ms(T0_NS) == ExposureLatency(FIELD_LIKE, LiveSettings(latency_ms=5.0), seed=1).latency_ms(T0_NS)


def test_complete_truth_lists_every_vehicle_near_the_footprint(scenario: Scenario, tmp_path: Path) -> None:
    world = World(scenario.world)
    traj = Trajectory(scenario)
    scene = TruthRecordingScene(Renderer(world, NADIR), traj, _sim_time, unix_of_mono_ns=lambda ns: ns / 1e9,
                                errors=scenario.errors)
    for k in range(3):
        scene.frame_for(T0_NS + k * 500_000_000)
    scene.frame_for(T0_NS)  # cached: not recorded twice
    assert len(scene.truth_frames) == 3
    scene.frame_for(T0_NS + 250_000_000)  # rendered ahead for an edge that never adopted it
    scene.forget(T0_NS + 250_000_000)
    assert [f.t_sim_s for f in scene.truth_frames] == sorted(f.t_sim_s for f in scene.truth_frames)
    assert len(scene.truth_frames) == 3
    frame = scene.truth_frames[0]
    assert frame.latency_ms == pytest.approx(scene.latency.latency_ms(T0_NS))
    visible = [v for v in frame.vehicles if v.visible]
    hidden = [v for v in frame.vehicles if not v.visible]
    assert visible and hidden, "expected vehicles both in view and within the margin outside it"
    assert any(not v.moving for v in visible), "parked vehicles should be in view"
    rendered = scene.frame_for(T0_NS)
    assert {v.vehicle_id for v in visible} == {b.vehicle_id for b in rendered.truth if b.labelled}
    # nothing listed is farther than footprint + margin: the footprint at 80 m spans < 100 m
    pose = rendered.pose
    for v in frame.vehicles:
        tr = world.truth_at(rendered.t_s, {v.vehicle_id})[0]
        assert np.hypot(tr.pos_ned_m[0] - pose.pos_ned_m[0], tr.pos_ned_m[1] - pose.pos_ned_m[1]) < TRUTH_MARGIN_M + 80
    # every vehicle of the world within the margin is listed
    near = {tr.vehicle_id for tr in world.truth_at(rendered.t_s)
            if np.hypot(tr.pos_ned_m[0] - pose.pos_ned_m[0], tr.pos_ned_m[1] - pose.pos_ned_m[1]) < TRUTH_MARGIN_M}
    assert near <= {v.vehicle_id for v in frame.vehicles}

    path = tmp_path / "truth.geojson"
    write_truth_geojson(scene.truth_frames, path)
    feats = json.loads(path.read_text())["features"]
    props = feats[0]["properties"]
    assert {"vehicle_id", "t_unix_s", "visible", "kind", "moving", "speed_m_s", "heading_deg", "t_sim_s"} <= set(props)
    assert sum(f["properties"]["visible"] for f in feats) == sum(len([v for v in f.vehicles if v.visible])
                                                                  for f in scene.truth_frames)

    telemetry = TelemetryErrors(scenario.errors, scenario.autopilot, scenario.origin, np.random.default_rng(0))
    doc = truth_errors(scenario, scene, telemetry, scene.truth_frames, 25.0)
    write_truth_errors(doc, tmp_path / "truth_errors.json")
    back = json.loads((tmp_path / "truth_errors.json").read_text())
    assert back["camera"]["mount_misalignment_deg"] == pytest.approx([0.4, -0.6, 0.5])
    assert back["camera"]["true"]["fx_px"] == pytest.approx(1.01 * back["camera"]["nominal"]["fx_px"])
    assert len(back["exposure_latency_ms"]["per_frame"]) == 3
    assert back["configured"]["terrain_relief_m"] == 4.0 and len(back["telemetry"]["t_sim_s"]) == 26


def test_exported_dem_is_the_world_terrain(scenario: Scenario, tmp_path: Path) -> None:
    world = World(scenario.world)
    dem = DemGrid(write_dem(world, tmp_path / "terrain.tif", cell_m=2.0))
    assert dem.crs == "EPSG:4326"
    from payload_app.geo.frames import ned_to_geodetic

    ne = np.random.default_rng(4).uniform(-140.0, 140.0, (50, 2))
    lat, lon, _ = ned_to_geodetic(np.column_stack([ne, np.zeros(50)]), world.origin)
    np.testing.assert_allclose(dem.height_amsl_m(lat, lon) - world.origin.alt_amsl_m,
                               world.terrain.height_m(ne[:, 0], ne[:, 1]), atol=0.02)


def test_error_budget_rows(scenario: Scenario, tmp_path: Path) -> None:
    geo = GeoSettings(mount_pitch_deg=-90.0)
    data = scenario.model_dump(mode="python")
    data["world"]["terrain"] = {"kind": "flat"}
    data["errors"] = {}
    ideal = Scenario.model_validate(data)
    row = budget_row(ideal, geo, 20, payload_terrain=True, dem_dir=tmp_path)
    assert row["samples"] == 20 and row["cep50_m"] < 0.02
    data["errors"] = {"mount_misalignment_deg": (0.0, 1.0, 0.0)}
    row = budget_row(Scenario.model_validate(data), geo, 20, payload_terrain=True, dem_dir=tmp_path)
    assert row["cep50_m"] == pytest.approx(80.0 * np.tan(np.radians(1.0)), rel=0.1)  # 1 deg pitch at 80 m AGL


def test_sitl_run_points_the_payload_at_the_world_dem(tmp_path: Path) -> None:
    from sitl.mission import MissionOptions, payload_config

    dem = tmp_path / "terrain.tif"
    write_dem(World(small_world_settings()), dem, cell_m=10.0)
    opts = MissionOptions(out_dir=tmp_path)
    assert payload_config(opts, dem).geo.terrain_file == dem
    assert payload_config(opts, None).geo.terrain_file is None
    other = tmp_path / "other.tif"
    other.write_bytes(dem.read_bytes())
    opts = MissionOptions(out_dir=tmp_path, config_overrides={"PAYLOAD_GEO__TERRAIN_FILE": f'"{other}"'})
    assert payload_config(opts, dem).geo.terrain_file == other  # an explicit choice wins


def test_sitl_run_inflight_refit_option_reaches_the_payload_profile(tmp_path: Path) -> None:
    """``sitl run --inflight-refit S`` sets the payload's ``geo.inflight_refit_s`` in both forms: the
    separate payload process's environment and the in-process profile; without it the profile's (off)."""
    from payload_app.cli import build_parser
    from sitl.cli import mission_options
    from sitl.launcher import payload_environ
    from sitl.mission import payload_config

    args = build_parser().parse_args(["sitl", "run", "--out", str(tmp_path), "--inflight-refit", "20"])
    opts = mission_options(args)
    assert payload_environ(opts, 5600)["PAYLOAD_GEO__INFLIGHT_REFIT_S"] == "20.0"
    assert payload_config(opts, None).geo.inflight_refit_s == 20.0
    plain = mission_options(build_parser().parse_args(["sitl", "run", "--out", str(tmp_path)]))
    assert payload_config(plain, None).geo.inflight_refit_s == 0.0



def test_sitl_run_no_render_ahead_reaches_sitl_up(tmp_path: Path) -> None:
    """``sitl run --no-render-ahead`` starts ``sitl up --no-render-ahead``; both parse it; on by default."""
    from payload_app.cli import build_parser
    from sitl.cli import mission_options
    from sitl.launcher import sim_command

    parser = build_parser()
    off = mission_options(parser.parse_args(["sitl", "run", "--out", str(tmp_path), "--no-render-ahead"]))
    on = mission_options(parser.parse_args(["sitl", "run", "--out", str(tmp_path)]))
    assert not off.render_ahead and on.render_ahead
    cmd = sim_command(off, 5600, duration_s=10.0, flies_plan=False)
    assert cmd[cmd.index("up") - 1:cmd.index("up") + 1] == ["sitl", "up"] and "--no-render-ahead" in cmd
    assert "--no-render-ahead" not in sim_command(on, 5600, duration_s=10.0, flies_plan=False)
    up = parser.parse_args(cmd[cmd.index("sitl"):])
    assert up.render_ahead is False
    assert parser.parse_args(["sitl", "up", "--out", str(tmp_path)]).render_ahead is True
