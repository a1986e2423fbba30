"""Lockstep accuracy run: the payload's own detector, geolocator and tracker in sim time.

``sitl run`` is real time: on a loaded machine the detector falls behind and most frame sets are
dropped, so its accuracy numbers then describe the load, not the payload. This runs the same
stages on every frame set of a fixed trigger rate, in sim time, independent of the machine:
the world rendered through the TRUE camera at the TRUE exposure instant, the detector
(:class:`~payload_app.detect.runtime.DetectorRuntime` of the profile), the
:class:`~payload_app.geo.geolocate.Geolocator` fed the telemetry the stub would send at the
stamped trigger instant (the scenario's ``[errors]``; one realisation, seed ``seed``) and the
world's DEM, and the :class:`~payload_app.track.tracker.Tracker`. No MAVLink, time sync or
bandwidth budget: what it measures is the geometry, detection and tracking chain.

Scored against the complete truth (vehicles visible in that frame): tracks updated in the frame
("observed") and coasting tracks separately: CEP50, R95, precision@5 m (fraction within 5 m of a
visible vehicle; coasting tracks against every vehicle near the footprint), h_acc calibration.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from payload_app.config import load_config
from payload_app.detect.runtime import DetectorRuntime
from payload_app.geo.frames import GeoOrigin
from payload_app.geo.geolocate import Geolocator, build_camera
from payload_app.track.tracker import Tracker
from payload_app.types import Modality, VehicleState
from sitl.autopilot.errors import TelemetryErrors
from sitl.autopilot.trajectory import Trajectory
from sitl.paths import DEFAULT_CONFIG, DEFAULT_SCENARIO, REPO_ROOT
from sitl.run_truth import TRUTH_MARGIN_M
from sitl.scenario import load_scenario
from sitl.world.dem import write_dem
from sitl.world.live import SyntheticScene
from sitl.world.renderer import Renderer
from sitl.world.truth import footprint_ne_m, vehicles_near_footprint
from sitl.world.world import World


def _stats(d: list[float], h: list[float]) -> dict[str, Any]:
    e, s = np.asarray(d, dtype=float), np.asarray(h, dtype=float)
    if not e.size:
        return {"n": 0}
    return {"n": int(e.size), "cep50_m": round(float(np.median(e)), 3), "r95_m": round(float(np.percentile(e, 95)), 3),
            "precision_at_5m": round(float(np.mean(e <= 5.0)), 3),
            "within_2.45_h_acc": round(float(np.mean(e <= 2.45 * s)), 3)}


def lockstep_accuracy(scenario_path: Path = DEFAULT_SCENARIO, profile_path: Path = DEFAULT_CONFIG,
                      duration_s: float = 120.0, rate_hz: float = 2.0, seed: int = 0,
                      payload_terrain: bool = True) -> dict[str, Any]:
    """Fly ``duration_s`` of the scenario from the start of its survey (see the module docstring)."""
    scenario = load_scenario(scenario_path)
    cfg = load_config(profile_path, environ={})
    det_cfg = cfg.detector
    if det_cfg.checkpoint is not None and not Path(det_cfg.checkpoint).is_absolute():
        det_cfg = det_cfg.model_copy(update={"checkpoint": REPO_ROOT / det_cfg.checkpoint})
    o = scenario.origin
    origin = GeoOrigin(o.lat_deg, o.lon_deg, o.alt_amsl_m)
    world = World(scenario.world, origin)
    nominal = build_camera(cfg.geo)
    traj = Trajectory(scenario, seed)
    scene = SyntheticScene(Renderer(world, nominal), traj, lambda ns: ns / 1e9, errors=scenario.errors, seed=seed)
    telemetry = TelemetryErrors(scenario.errors, scenario.autopilot, o, np.random.default_rng(seed))
    detector = DetectorRuntime(det_cfg)
    detector.start()
    tracker = Tracker(cfg.tracker)
    observed_d, observed_h, coast_d, coast_h = [], [], [], []
    visible_points = covered = 0
    with tempfile.TemporaryDirectory() as tmp:
        geo = cfg.geo.model_copy(update={"terrain_file": write_dem(world, Path(tmp) / "terrain.tif")
                                         if payload_terrain else None})
        locator = Geolocator(geo, nominal, origin=origin)
        t0 = traj.phase_named("survey").t_start_s
        for t in t0 + np.arange(0.0, duration_s, 1.0 / rate_hz):
            key = round(float(t) * 1e9)
            frame = scene.frame_for(key)
            told = traj.state_at(float(t))
            lat, lon, alt, rel = telemetry.position(told, float(t))
            q = telemetry.attitude(told.q_ned_frd, float(t)).as_quat(scalar_first=True)
            t_boot_ms = float(t) * 1000.0
            state = VehicleState(t_boot_ms=t_boot_ms, lat_deg=lat, lon_deg=lon, alt_amsl_m=alt, alt_rel_home_m=rel,
                                 vel_ned_m_s=told.vel_ned_m_s, q_ned_frd=tuple(float(x) for x in q),  # type: ignore[arg-type]
                                 home_alt_amsl_m=o.alt_amsl_m, rate_frd_rad_s=told.rates_frd_rad_s)
            detections = detector.detect_sync(frame.stacked(), Modality.ALL)
            targets, _ = locator.locate_all(detections, state)
            tracks = tracker.update(targets, t_boot_ms, locator.footprint(state))
            visible = np.array([b.truth.pos_ned_m[:2] for b in frame.truth if b.labelled]).reshape(-1, 2)
            pose = frame.pose
            poly = footprint_ne_m(world, scene.true_camera, pose.pos_ned_m, pose.q_ned_frd)
            near = np.array([tr.pos_ned_m[:2] for tr in vehicles_near_footprint(world, frame.t_s, poly,
                                                                                TRUTH_MARGIN_M)]).reshape(-1, 2)
            got = []
            for tr in tracks:
                h_acc = float(np.sqrt(tr.cov_ne_m2[0][0] + tr.cov_ne_m2[1][1]))
                if tr.state == "confirmed" and tr.last_seen_boot_ms == t_boot_ms and len(visible):
                    observed_d.append(float(np.min(np.linalg.norm(visible - np.asarray(tr.pos_ned_m), axis=1))))
                    observed_h.append(h_acc)
                    got.append(tr.pos_ned_m)
                elif tr.state == "coasting" and len(near):
                    coast_d.append(float(np.min(np.linalg.norm(near - np.asarray(tr.pos_ned_m), axis=1))))
                    coast_h.append(h_acc)
            visible_points += len(visible)
            if got and len(visible):
                g = np.asarray(got)
                covered += int(np.sum(np.min(np.linalg.norm(visible[:, None, :] - g[None], axis=2), axis=1) <= 5.0))
    detector.close()
    return {"scenario": str(scenario_path), "duration_s": duration_s, "rate_hz": rate_hz, "seed": seed,
            "payload_terrain": payload_terrain, "observed": _stats(observed_d, observed_h),
            "coasting": _stats(coast_d, coast_h),
            "coasting_share": round(len(coast_d) / max(len(coast_d) + len(observed_d), 1), 3),
            "recall_visible_5m": round(covered / max(visible_points, 1), 3)}
