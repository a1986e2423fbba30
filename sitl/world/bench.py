"""Benchmark of the synthetic world: world build, live render per frame set, dataset writer throughput.

``run(quick)`` returns wall and CPU numbers; on a shared machine the CPU figures (``time.process_time``
of this process, one thread) are the comparable ones, the wall figures depend on the load
recorded beside them (1-minute load average at the start and end of each part).

* ``live_render``: the field scenario (``config/scenarios/field.toml``, the demo) as ``sitl up``
  renders it: the scenario's world and true camera along the stub's true trajectory, one RGB +
  thermal + event frame set per trigger (4 Hz), day and night. Per frame set: median and p95
  of CPU and wall milliseconds, and the median CPU milliseconds of each render stage
  (:data:`sitl.world.renderer.RENDER_STAGES`) and of each modality (RGB: its sensor model;
  thermal: its sensor model and AGC; event: its sub-frames and the DVS simulation; shared: the
  poses, vehicle solids, the full pass that feeds all three, and the truth boxes).
* ``render_day`` / ``render_night``: the dataset writer's renderer (default 1 km world, random passes).
* ``writer_N_workers``: ``write_dataset`` frames/s (wall) and frames per CPU-second.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from payload_app.geo.geolocate import build_camera
from payload_app.geo.settings import GeoSettings
from sitl.world.dataset import write_dataset
from sitl.world.poses import random_pass
from sitl.world.renderer import RENDER_STAGES, Renderer
from sitl.world.settings import WorldSettings
from sitl.world.world import World

FIELD_SCENARIO = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "field.toml"
LIVE_TARGET_MS = 60.0
WRITER_TARGET_FPS = 20.0
"""Issue 12: a live render within 60 ms, the dataset writer at >= 20 frames/s on the 2 cores."""
MODALITY_STAGES: dict[str, tuple[str, ...]] = {
    "rgb": ("rgb_sensor",),
    "thermal": ("thermal_sensor",),
    "event": ("event_subpasses", "event_sim"),
    "shared": ("scene", "full_pass", "truth"),
}


def _timed(fn: Any) -> tuple[Any, float, float]:
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t_wall, time.process_time() - t_cpu


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def _ms_stats(seconds: list[float]) -> dict[str, float]:
    ms = 1000.0 * np.asarray(seconds)
    return {"median": round(float(np.median(ms)), 1), "p95": round(float(np.percentile(ms, 95)), 1)}


def live_render(frames: int, scenario_path: Path = FIELD_SCENARIO) -> dict[str, Any]:
    """Frame sets of the live SITL cameras along the scenario's survey (4 Hz), day and night."""
    from sitl.scenario import load_scenario
    from sitl.world.live import scene_from_scenario

    scenario = load_scenario(scenario_path)
    scene, wall, cpu = _timed(lambda: scene_from_scenario(scenario, lambda t_ns: t_ns / 1e9))
    out: dict[str, Any] = {"scenario": scenario.name, "frames": frames, "interval_s": 0.25,
                           "build": {"wall_s": round(wall, 3), "cpu_s": round(cpu, 3)}}
    survey = [p for p in scene.trajectory.phases if p.name == "survey"]  # type: ignore[attr-defined]
    t0 = survey[0].t_start_s + 5.0 if survey else 30.0
    renderer = scene.renderer
    for tod in ("day", "night"):
        renderer.events.reset()
        rng = np.random.default_rng([scenario.world.seed, 4001])
        renderer.render(scene.poses, t0 - 0.25, tod, rng)  # caches of this time of day
        cpu_s, wall_s, stages = [], [], []
        load0 = _load()
        for k in range(frames):
            _, wall, cpu = _timed(lambda k=k, tod=tod, rng=rng: renderer.render(scene.poses, t0 + 0.25 * k, tod, rng))
            cpu_s.append(cpu)
            wall_s.append(wall)
        # the same frame sets again (same sensor history), timed per stage
        renderer.events.reset()
        rng = np.random.default_rng([scenario.world.seed, 4001])
        renderer.render(scene.poses, t0 - 0.25, tod, rng)
        renderer.time_stages = True
        for k in range(frames):
            renderer.render(scene.poses, t0 + 0.25 * k, tod, rng)
            stages.append(dict(renderer.last_stage_cpu_s))
        renderer.time_stages = False
        per_stage = {name: round(1000 * float(np.median([s[name] for s in stages])), 2) for name in RENDER_STAGES}
        per_modality = {m: round(1000 * float(np.median([sum(s[n] for n in names) for s in stages])), 2)
                        for m, names in MODALITY_STAGES.items()}
        cpu_stats = _ms_stats(cpu_s)
        out[tod] = {"cpu_ms": cpu_stats, "wall_ms": _ms_stats(wall_s), "stage_cpu_ms_median": per_stage,
                    "modality_cpu_ms_median": per_modality, "within_target_cpu": cpu_stats["median"] <= LIVE_TARGET_MS,
                    "load_avg_1m": [load0, _load()]}
    out["target_ms"] = LIVE_TARGET_MS
    return out


def run(quick: bool = False) -> dict[str, Any]:
    """Numbers for the field scenario's live render and the default 1 km world's dataset writer."""
    results: dict[str, Any] = {"load_avg_1m": _load(), "cpu_count": os.cpu_count()}
    results["live_render"] = live_render(10 if quick else 40)
    world, wall, cpu = _timed(lambda: World(WorldSettings(seed=0)))
    results["world_build"] = {"wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "vehicles": len(world.vehicles),
                              "buildings_and_boxes": len(world.clutter.boxes), "trees": len(world.clutter.trees)}
    renderer, wall, cpu = _timed(lambda: Renderer(world, build_camera(GeoSettings())))
    results["rasters_build"] = {"wall_s": round(wall, 3), "cpu_s": round(cpu, 3)}
    n = 10 if quick else 40
    rng = np.random.default_rng(0)
    for tod in ("day", "night"):
        fp = random_pass(np.random.default_rng(1), world.settings.size_m, 100.0, n * 0.5)
        renderer.render(fp.pose_at, 100.0, tod, rng)  # warm caches
        _, wall, cpu = _timed(lambda fp=fp, tod=tod: [renderer.render(fp.pose_at, 100.0 + 0.5 * k, tod, rng)
                                                      for k in range(n)])
        results[f"render_{tod}"] = {"frames": n, "ms_per_frame_wall": round(1000 * wall / n, 1),
                                    "ms_per_frame_cpu": round(1000 * cpu / n, 1)}
    frames = 20 if quick else 100
    for workers in (1, 2):
        load0 = _load()
        with tempfile.TemporaryDirectory() as tmp:
            summary = write_dataset(tmp, frames, renderer, seed=0, workers=workers, progress=False)
        results[f"writer_{workers}_workers"] = {
            "frames": frames, "frames_per_s_wall": round(summary.frames_per_s, 1),
            "frames_per_cpu_s": round(summary.frames / max(summary.cpu_s, 1e-9), 1),
            "boxes_per_frame": round(summary.boxes / frames, 2), "load_avg_1m": [load0, _load()],
        }
    results["writer_target_fps"] = WRITER_TARGET_FPS
    results["load_avg_1m_end"] = _load()
    return results
