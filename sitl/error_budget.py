"""``payload-app bench error-budget``: the geolocation error each source of the budget causes alone.

Monte Carlo through the project's own :class:`~payload_app.geo.geolocate.Geolocator`, in the
scenario's own world and flight (default: ``config/scenarios/field.toml`` with the SITL profile
``config/sitl.toml``): for each sample a random time of the survey leg, a random pixel, and an
independent realisation of the error processes (seed = sample index). The TRUE ground point is
where that pixel's ray through the TRUE camera (misalignment, focal length, principal point), at
the TRUE exposure instant (trigger + latency + jitter) and TRUE pose, meets the TRUE terrain.
The payload locates the same pixel with its calibrated camera, the telemetry the stub would
send at the trigger instant (attitude, GPS and altitude errors) and its ground model: the
world's exported DEM (``terrain.tif``) or, in the rows saying so, the flat plane at home.

Rows: every key of the scenario's ``[errors]`` alone (the others 0), then all of them together,
with and without the DEM. Numbers: CEP50 and R95 of the horizontal error (m), the median h_acc the
payload reported and the fraction of errors within 2.45 h_acc (about 0.95 when h_acc is honest).
The point located is the ground point (no vehicle height), so the detector plays no part.

:func:`rendered_boxes_row` adds the vehicles themselves: frames rendered through the TRUE camera
along the flight (one realisation of every error, as in a real flight), every fully visible
labelled vehicle's truth box located as a perfect detection would be (box centre, the profile's
anchor and vehicle height), against the vehicle's true centre: what the detector-free part of
the chain delivers, before tracking.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from payload_app.config import load_config
from payload_app.geo.frames import GeoOrigin
from payload_app.geo.geolocate import Geolocator, GeoRejected, build_camera
from payload_app.geo.settings import GeoSettings
from payload_app.types import Detection
from sitl.autopilot.errors import TelemetryErrors
from sitl.autopilot.trajectory import Trajectory
from sitl.scenario import ErrorSettings, Scenario, load_scenario
from sitl.world.dem import write_dem
from sitl.world.live import SyntheticScene
from sitl.world.renderer import Renderer
from sitl.world.true_camera import ExposureLatency, true_camera
from sitl.world.world import World

REPO_ROOT = Path(__file__).resolve().parents[1]
SCENARIO = REPO_ROOT / "config" / "scenarios" / "field.toml"
PROFILE = REPO_ROOT / "config" / "sitl.toml"
PIXEL_MARGIN_PX = 10.0


def _sources(errors: ErrorSettings) -> list[tuple[str, dict[str, Any]]]:
    """(label, [errors] overrides) of every non-zero source alone, keeping the taus it needs."""
    e = errors
    rows: list[tuple[str, dict[str, Any]]] = [
        ("attitude_noise_deg", {"attitude_noise_deg": e.attitude_noise_deg}),
        ("attitude_bias_deg", {"attitude_bias_deg": e.attitude_bias_deg, "bias_tau_s": e.bias_tau_s}),
        ("heading_bias_deg", {"heading_bias_deg": e.heading_bias_deg, "bias_tau_s": e.bias_tau_s}),
        ("gps_noise_m", {"gps_noise_m": e.gps_noise_m, "gps_tau_s": e.gps_tau_s}),
        ("altitude_bias_m", {"altitude_bias_m": e.altitude_bias_m, "bias_tau_s": e.bias_tau_s}),
        ("mount_misalignment_deg", {"mount_misalignment_deg": e.mount_misalignment_deg}),
        ("exposure_latency_ms", {"exposure_latency_ms": e.exposure_latency_ms}),
        ("exposure_jitter_ms", {"exposure_jitter_ms": e.exposure_jitter_ms}),
        ("focal_error", {"focal_error": e.focal_error}),
        ("principal_point_error_px", {"principal_point_error_px": e.principal_point_error_px}),
        ("terrain_relief_m", {"terrain_relief_m": e.terrain_relief_m}),
    ]
    return [(label, upd) for label, upd in rows if any(
        (any(v) if isinstance(v, tuple) else v) for k, v in upd.items() if not k.endswith("tau_s"))]


def _scenario_with(base: Scenario, errors: dict[str, Any]) -> Scenario:
    """``base`` with only ``errors`` in its ``[errors]`` table (its world flat unless they add relief)."""
    data = base.model_dump(mode="python")
    data["errors"] = errors
    data["world"]["terrain"] = {"kind": "flat"}
    return Scenario.model_validate(data)


_WORLDS: dict[tuple[str, float], tuple[World, Path]] = {}


def _world_and_dem(scenario: Scenario, dem_dir: Path) -> tuple[World, Path]:
    """The scenario's world and its exported DEM, built once per terrain relief."""
    key = (str(dem_dir), scenario.errors.terrain_relief_m)
    if key not in _WORLDS:
        o = scenario.origin
        world = World(scenario.world, GeoOrigin(o.lat_deg, o.lon_deg, o.alt_amsl_m))
        _WORLDS[key] = (world, write_dem(world, dem_dir / f"terrain_{len(_WORLDS)}.tif"))
    return _WORLDS[key]


def budget_row(scenario: Scenario, geo: GeoSettings, n: int, *, payload_terrain: bool, seed0: int = 0,
               dem_dir: Path) -> dict[str, Any]:
    """CEP50 etc. (see the module docstring) of ``n`` samples in ``scenario``'s world and errors."""
    o = scenario.origin
    origin = GeoOrigin(o.lat_deg, o.lon_deg, o.alt_amsl_m)
    world, dem = _world_and_dem(scenario, dem_dir)
    nominal = build_camera(geo)
    cam_true = true_camera(nominal, scenario.errors, scenario.world.live)
    settings = geo
    if payload_terrain:
        settings = geo.model_copy(update={"terrain_file": dem, "terrain_grid_file": None})
    else:
        settings = geo.model_copy(update={"terrain_file": None, "terrain_grid_file": None})
    locator = Geolocator(settings, nominal, origin=origin)
    traj = Trajectory(scenario, 0)
    survey = traj.phase_named("survey")
    rng = np.random.default_rng([seed0, 77])
    k = nominal.intrinsics
    errs, h_acc = [], []
    for i in range(n):
        t_trigger = float(rng.uniform(survey.t_start_s, survey.t_end_s))
        uv = np.array([rng.uniform(PIXEL_MARGIN_PX, k.width_px - 1 - PIXEL_MARGIN_PX),
                       rng.uniform(PIXEL_MARGIN_PX, k.height_px - 1 - PIXEL_MARGIN_PX)])
        latency_ms = ExposureLatency(scenario.errors, scenario.world.live, seed=i).latency_ms(i)
        true_state = traj.state_at(t_trigger + latency_ms / 1000.0)
        cam_pos = cam_true.camera_position_ned(true_state.pos_ned_m, true_state.q_ned_frd)
        ray = cam_true.pixel_rays_ned(uv[None, :], true_state.q_ned_frd)
        hit = world.terrain.intersect(cam_pos, ray, iterations=12)[0]
        if not np.isfinite(hit).all():
            continue
        telemetry = TelemetryErrors(scenario.errors, scenario.autopilot, o, np.random.default_rng([seed0, i]))
        state = telemetry.told_state(traj.state_at(t_trigger), t_trigger, home_alt_amsl_m=o.alt_amsl_m)
        try:
            target = locator.locate_pixel((float(uv[0]), float(uv[1])), state)
        except GeoRejected:
            continue
        errs.append(float(np.hypot(target.pos_ned_m[0] - hit[0], target.pos_ned_m[1] - hit[1])))
        h_acc.append(target.h_acc_m)
    return _summary(errs, h_acc)


def _summary(errs: list[float], h_acc: list[float]) -> dict[str, Any]:
    e, h = np.asarray(errs), np.asarray(h_acc)
    return {
        "samples": int(e.size),
        "cep50_m": round(float(np.median(e)), 3) if e.size else None,
        "r95_m": round(float(np.percentile(e, 95)), 3) if e.size else None,
        "precision_at_5m": round(float(np.mean(e <= 5.0)), 3) if e.size else None,
        "median_h_acc_m": round(float(np.median(h)), 3) if h.size else None,
        "within_2.45_h_acc": round(float(np.mean(e <= 2.45 * h)), 3) if e.size else None,
    }


def rendered_boxes_row(scenario: Scenario, geo: GeoSettings, frames: int, *, payload_terrain: bool,
                       dem_dir: Path, seed: int = 0) -> dict[str, Any]:
    """Truth boxes of ``frames`` rendered frames along the survey, located by the payload (see the
    module docstring)."""
    o = scenario.origin
    origin = GeoOrigin(o.lat_deg, o.lon_deg, o.alt_amsl_m)
    world, dem = _world_and_dem(scenario, dem_dir)
    nominal = build_camera(geo)
    settings = geo.model_copy(update={"terrain_file": dem if payload_terrain else None, "terrain_grid_file": None})
    locator = Geolocator(settings, nominal, origin=origin)
    traj = Trajectory(scenario, seed)
    scene = SyntheticScene(Renderer(world, nominal), traj, lambda ns: ns / 1e9, errors=scenario.errors, seed=seed)
    telemetry = TelemetryErrors(scenario.errors, scenario.autopilot, o, np.random.default_rng(seed))
    survey = traj.phase_named("survey")
    errs, h_acc = [], []
    for t_trigger in np.linspace(survey.t_start_s, survey.t_end_s, frames):
        frame = scene.frame_for(round(float(t_trigger) * 1e9))
        boxes = [b for b in frame.truth if b.labelled and b.truncation == 0.0 and b.occlusion < 0.2]
        if not boxes:
            continue
        state = telemetry.told_state(traj.state_at(float(t_trigger)), float(t_trigger), home_alt_amsl_m=o.alt_amsl_m)
        targets, _ = locator.locate_all([Detection(b.box_xyxy_px, 1.0) for b in boxes], state)
        by_box = {tg.detection.box_xyxy_px: tg for tg in targets}
        for b in boxes:
            tg = by_box.get(b.box_xyxy_px)
            if tg is not None:
                errs.append(float(np.hypot(tg.pos_ned_m[0] - b.truth.pos_ned_m[0],
                                           tg.pos_ned_m[1] - b.truth.pos_ned_m[1])))
                h_acc.append(tg.h_acc_m)
    return _summary(errs, h_acc) | {"frames": frames}


def error_budget(scenario_path: Path = SCENARIO, profile_path: Path = PROFILE, n: int = 400) -> dict[str, Any]:
    """Every row of the budget (see the module docstring)."""
    base = load_scenario(scenario_path)
    geo = load_config(profile_path, environ={}).geo
    relief = base.errors.terrain_relief_m
    rows: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        dem_dir = Path(tmp)
        for label, upd in _sources(base.errors):
            sc = _scenario_with(base, upd)
            rows[label] = budget_row(sc, geo, n, payload_terrain=label != "terrain_relief_m", dem_dir=dem_dir)
            if label == "terrain_relief_m":
                rows["terrain_relief_m, payload uses terrain.tif"] = budget_row(sc, geo, n, payload_terrain=True,
                                                                              dem_dir=dem_dir)
        all_errors = base.errors.model_dump(mode="python")
        sc = _scenario_with(base, all_errors)
        rows["all, payload uses terrain.tif"] = budget_row(sc, geo, n, payload_terrain=True, dem_dir=dem_dir)
        if relief > 0:
            rows["all, payload assumes flat ground"] = budget_row(sc, geo, n, payload_terrain=False, dem_dir=dem_dir)
        rows["none (ideal geometry)"] = budget_row(_scenario_with(base, {}), geo, n, payload_terrain=True,
                                                   dem_dir=dem_dir)
        frames = max(10, n // 4)
        rows["rendered truth boxes, all errors, payload uses terrain.tif"] = rendered_boxes_row(
            sc, geo, frames, payload_terrain=True, dem_dir=dem_dir)
        rows["rendered truth boxes, no errors"] = rendered_boxes_row(
            _scenario_with(base, {}), geo, frames, payload_terrain=True, dem_dir=dem_dir)
        _WORLDS.clear()
    return {"scenario": str(scenario_path.relative_to(REPO_ROOT) if scenario_path.is_relative_to(REPO_ROOT)
                            else scenario_path),
            "profile": str(profile_path.relative_to(REPO_ROOT) if profile_path.is_relative_to(REPO_ROOT)
                           else profile_path),
            "configured": base.errors.model_dump(mode="json"),
            "samples_per_row": n, "rows": rows, "load_avg_1m": os.getloadavg()[0]}


def run(quick: bool = False) -> dict[str, Any]:
    """``payload-app bench error-budget`` (400 samples per row; 100 with ``--quick``)."""
    return error_budget(n=100 if quick else 400)

