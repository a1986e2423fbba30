"""Benchmark of the synthetic world: world build, render time per frame, dataset writer throughput.

``run(quick)`` returns wall and CPU numbers; on a shared machine the CPU figures (frames per
CPU-second) are the comparable ones, the wall figures depend on the load recorded beside them.
"""

from __future__ import annotations

import os
import tempfile
import time
from typing import Any

import numpy as np

from payload_app.geo.geolocate import build_camera
from payload_app.geo.settings import GeoSettings
from sitl.world.dataset import write_dataset
from sitl.world.poses import random_pass
from sitl.world.renderer import Renderer
from sitl.world.settings import WorldSettings
from sitl.world.world import World


def _timed(fn: Any) -> tuple[Any, float, float]:
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t_wall, time.process_time() - t_cpu


def run(quick: bool = False) -> dict[str, Any]:
    """Numbers for the default 1 km world: build, per-frame render, writer at 1 and 2 workers."""
    results: dict[str, Any] = {"load_avg_1m": os.getloadavg()[0]}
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
        with tempfile.TemporaryDirectory() as tmp:
            summary = write_dataset(tmp, frames, renderer, seed=0, workers=workers, progress=False)
        results[f"writer_{workers}_workers"] = {
            "frames": frames, "frames_per_s_wall": round(summary.frames_per_s, 1),
            "frames_per_cpu_s": round(summary.frames / max(summary.cpu_s, 1e-9), 1),
            "boxes_per_frame": round(summary.boxes / frames, 2),
        }
    results["load_avg_1m_end"] = os.getloadavg()[0]
    return results
