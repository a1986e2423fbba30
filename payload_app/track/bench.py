"""``payload-app bench track``: tracker update time vs number of targets, geolocation throughput.

Targets are vehicles on a 25 m grid driving at 8-12 m/s, measured with 1 m noise at 10 Hz; the
tracker is warmed up until every track is confirmed, then each update is timed. Geolocation is
timed per detection through :meth:`Geolocator.locate_all` (pose once per frame, as the pipeline does)
and through single :meth:`Geolocator.locate` calls.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from payload_app.geo.frames import GeoOrigin, ned_to_geodetic, quat_from_euler_deg
from payload_app.geo.geolocate import Geolocator
from payload_app.geo.settings import GeoSettings
from payload_app.track.settings import TrackerSettings
from payload_app.track.tracker import Tracker
from payload_app.types import Detection, GeoTarget, VehicleState

ORIGIN = GeoOrigin(47.3977, 8.5456, 488.0)
DT_MS = 100.0
SIGMA_M = 1.0


def _targets(truth_ne_m: np.ndarray, t_boot_ms: float, rng: np.random.Generator) -> list[GeoTarget]:
    meas = truth_ne_m + rng.normal(0.0, SIGMA_M, truth_ne_m.shape)
    lat, lon, _ = ned_to_geodetic(np.column_stack([meas, np.zeros(len(meas))]), ORIGIN)
    var = SIGMA_M**2
    return [
        GeoTarget(Detection((0.0, 0.0, 10.0, 10.0), 0.9), t_boot_ms, float(la), float(lo), ORIGIN.alt_amsl_m,
                  (float(n), float(e), 0.0), ((var, 0.0), (0.0, var)), float(np.sqrt(2 * var)), 1.0, 50.0)
        for (n, e), la, lo in zip(meas, np.atleast_1d(lat), np.atleast_1d(lon), strict=True)
    ]


def tracker_update_ms(n_targets: int, frames: int, warmup: int = 10, seed: int = 0) -> dict[str, float]:
    """Median / p95 / max milliseconds of one :meth:`Tracker.update` with ``n_targets`` targets."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n_targets)))
    grid = np.array([(25.0 * (i // side), 25.0 * (i % side)) for i in range(n_targets)])
    vel = rng.uniform(8.0, 12.0, (n_targets, 1)) * np.array([[1.0, 0.0]])
    tracker = Tracker(TrackerSettings())
    # Measurements are prepared before timing so only the tracker is measured.
    frames_targets = [_targets(grid + vel * k * DT_MS / 1000.0, k * DT_MS, rng) for k in range(warmup + frames)]
    times = []
    for k, targets in enumerate(frames_targets):
        t0 = time.perf_counter()
        out = tracker.update(targets, k * DT_MS)
        if k >= warmup:
            times.append((time.perf_counter() - t0) * 1000.0)
    confirmed = sum(1 for t in out if t.state == "confirmed")
    return {
        "targets": n_targets,
        "median_ms": float(np.median(times)),
        "p95_ms": float(np.percentile(times, 95)),
        "max_ms": float(np.max(times)),
        "confirmed_tracks": confirmed,
    }


def geolocation_rate(n_detections: int, repeats: int) -> dict[str, float]:
    """Detections located per second, batched per frame and one call at a time."""
    geo = Geolocator(GeoSettings(mount_pitch_deg=-70.0), origin=ORIGIN)
    state = VehicleState(
        t_boot_ms=0.0, lat_deg=ORIGIN.lat_deg, lon_deg=ORIGIN.lon_deg, alt_amsl_m=ORIGIN.alt_amsl_m + 100.0,
        alt_rel_home_m=100.0, vel_ned_m_s=(8.0, 0.0, 0.0),
        q_ned_frd=tuple(float(x) for x in quat_from_euler_deg(2.0, -1.0, 30.0)),  # type: ignore[arg-type]
        home_alt_amsl_m=ORIGIN.alt_amsl_m,
    )
    rng = np.random.default_rng(1)
    centres = rng.uniform([20, 20], [370, 280], (n_detections, 2))
    dets = [Detection((u - 8, v - 5, u + 8, v + 5), 0.9) for u, v in centres]
    t0 = time.perf_counter()
    for _ in range(repeats):
        targets, _ = geo.locate_all(dets, state)
    batched = repeats * n_detections / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _ in range(repeats):
        for d in dets:
            geo.locate(d, state)
    single = repeats * n_detections / (time.perf_counter() - t0)
    return {"detections_per_frame": n_detections, "located": len(targets),
            "batched_per_s": float(batched), "single_calls_per_s": float(single)}


def run(quick: bool) -> dict[str, Any]:
    frames = 20 if quick else 200
    updates = [tracker_update_ms(n, frames) for n in (1, 10, 50, 200)]
    at_50 = next(u for u in updates if u["targets"] == 50)
    return {
        "tracker_update": updates,
        "tracker_50_targets_median_ms": at_50["median_ms"],
        "tracker_target_ms": 2.0,
        "tracker_target_met": at_50["median_ms"] <= 2.0,
        "geolocation": geolocation_rate(20, 5 if quick else 50),
    }
