"""Coasting that tells the truth, against the SITL traffic (real World routes, real camera footprint,
real Tracker and TrackScheduler; detections are truth plus a slowly varying bias and noise, no
renderer and no detector, so the test isolates the tracker's and the reporter's honesty)."""

from __future__ import annotations

import numpy as np

from payload_app.geo.frames import GeoOrigin, ned_to_geodetic, quat_from_euler_deg
from payload_app.geo.geolocate import Geolocator
from payload_app.geo.settings import GeoSettings
from payload_app.report.budget import TrackScheduler
from payload_app.report.encoders import h_acc_m
from payload_app.report.settings import ReportSettings
from payload_app.track.settings import TrackerSettings
from payload_app.track.tracker import Tracker
from payload_app.types import Detection, GeoTarget, VehicleState
from sitl.world.world import World

BIAS_M, NOISE_M, RECALL, BIAS_TAU_S = 1.2, 0.6, 0.85, 60.0


def _uav(t_s: float) -> tuple[np.ndarray, float]:
    """A 300 x 150 m racetrack at 10 m/s: north/east metres and heading, degrees."""
    s = t_s % 90.0
    if s < 30:
        return np.array([-150 + 10 * s, -75.0]), 0.0
    if s < 45:
        return np.array([150.0, -75 + 10 * (s - 30)]), 90.0
    if s < 75:
        return np.array([150 - 10 * (s - 45), 75.0]), 180.0
    return np.array([-150.0, 75 - 10 * (s - 75)]), 270.0


def fly(duration_s: float = 180.0, seed: int = 0) -> dict[str, np.ndarray]:
    """Errors and h_acc of every observed and coasting report (2 Hz frames, default report settings)."""
    rng = np.random.default_rng(seed)
    world = World()
    o = world.origin
    geo = Geolocator(GeoSettings(hfov_deg=40.0, mount_pitch_deg=-70.0), origin=GeoOrigin(o.lat_deg, o.lon_deg,
                                                                                        o.alt_amsl_m))
    tracker = Tracker(TrackerSettings())
    rs = ReportSettings()
    sched = TrackScheduler(rs.report_rate_hz, rs.max_coast_h_acc_m, rs.coast_report_rate_hz, rs.coast_in_view)
    bias, dt = np.zeros(2), 0.5
    var = BIAS_M**2 + NOISE_M**2
    out: dict[str, list[tuple[float, float]]] = {"observed": [], "coasting": []}
    followed: dict[int, int] = {}
    for k in range(int(duration_s / dt)):
        t = 60.0 + k * dt
        pos, hdg = _uav(t)
        lat, lon, alt = ned_to_geodetic(np.array([pos[0], pos[1], -100.0]), o)
        vel = 10.0 * np.array([np.cos(np.radians(hdg)), np.sin(np.radians(hdg)), 0.0])
        state = VehicleState(t_boot_ms=t * 1000, lat_deg=float(lat), lon_deg=float(lon), alt_amsl_m=float(alt),
                             alt_rel_home_m=100.0, vel_ned_m_s=(float(vel[0]), float(vel[1]), 0.0),
                             q_ned_frd=tuple(float(c) for c in quat_from_euler_deg(0.0, 0.0, hdg)))
        footprint = geo.footprint(state)
        assert footprint is not None
        truth = np.array([[p.north_m, p.east_m] for p in world.vehicles_at(t)])
        a = np.exp(-dt / BIAS_TAU_S)
        bias = a * bias + np.sqrt(1 - a * a) * BIAS_M * rng.normal(size=2)
        targets = []
        for i in np.flatnonzero(footprint.contains(truth)):
            if rng.random() > RECALL:
                continue
            z = truth[i] + bias + NOISE_M * rng.normal(size=2)
            la, lo, al = ned_to_geodetic(np.array([z[0], z[1], 0.0]), o)
            targets.append(GeoTarget(Detection((0, 0, 10, 10), 0.9), t * 1000, float(la), float(lo), float(al),
                                     (float(z[0]), float(z[1]), 0.0), ((var, 0.0), (0.0, var)),
                                     float(np.sqrt(2 * var)), 1.0, 100.0))
        sched.update(tracker.update(targets, t * 1000, footprint), t)
        for track in sched.due(t):
            sched.mark_sent(track, t)
            if track.state == "lost":
                continue
            d = np.hypot(*(truth - np.array(track.pos_ned_m)).T)
            if track.state == "confirmed":
                followed[track.track_id] = int(np.argmin(d))
                out["observed"].append((float(d.min()), h_acc_m(track.cov_ne_m2)))
            else:
                out["coasting"].append((float(d[followed[track.track_id]]), h_acc_m(track.cov_ne_m2)))
    return {k: np.array(v) for k, v in out.items()}


def test_coasting_h_acc_covers_the_real_error_and_coasting_stays_a_minority() -> None:
    res = fly()
    obs, coast = res["observed"], res["coasting"]
    calibration = {k: float(np.mean(v[:, 0] <= 2.45 * v[:, 1])) for k, v in res.items()}
    share = len(coast) / (len(obs) + len(coast))
    print(calibration, f"coasting share {share:.3f}", f"coasting p95 {np.percentile(coast[:, 0], 95):.1f} m")
    assert 0.85 <= calibration["coasting"] <= 0.99 and calibration["observed"] >= 0.85
    assert share <= 0.32
    assert coast[:, 1].max() <= ReportSettings().max_coast_h_acc_m + 1e-9  # nothing reported past the bound
