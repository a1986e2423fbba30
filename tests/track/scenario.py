"""A pure-numpy flight over moving vehicles, through the real camera model, geolocator and tracker.

The UAV flies north at 100 m AGL with a camera 25 deg off nadir and rocks +-3 deg in roll and
+-2 deg in pitch. Detections come from projecting each vehicle's 3-D centre with the true pose
(1 px noise, 90 % recall, a little clutter); the geolocator then sees a state with 0.5 deg
attitude noise, 1 m altitude noise and a 10 ms (1-sigma) time-stamp jitter.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pymap3d
from scipy.spatial.transform import Rotation

from payload_app.geo.frames import GeoOrigin, quat_from_euler_deg
from payload_app.geo.geolocate import Geolocator
from payload_app.geo.settings import GeoSettings
from payload_app.track.settings import TrackerSettings
from payload_app.track.tracker import Tracker
from payload_app.types import Detection, GeoTarget, Track, VehicleState

LAT0, LON0, HOME_AMSL = 47.3977, 8.5456, 488.0
ORIGIN = GeoOrigin(LAT0, LON0, HOME_AMSL)
AGL_M = 100.0
UAV_SPEED_M_S = 6.0
VEHICLE_HEIGHT_M = 1.5
# (north0, east0, v_north, v_east) of each vehicle.
VEHICLES = np.array([
    [30.0, -25.0, 7.0, 0.0],
    [50.0, -12.0, 6.0, 0.0],
    [80.0, 0.0, 5.0, 0.5],
    [140.0, 12.0, -3.0, 0.0],
    [20.0, 20.0, 6.5, -0.3],
    [60.0, 40.0, 5.5, -1.0],
])


def uav_attitude_deg(t_s: float) -> tuple[float, float, float]:
    return 3.0 * np.sin(0.5 * t_s), 2.0 * np.sin(0.3 * t_s + 1.0), 0.0


def uav_position_ned(t_s: float) -> np.ndarray:
    return np.array([UAV_SPEED_M_S * t_s, 0.0, -AGL_M])


def vehicle_positions(t_s: float) -> np.ndarray:
    """(V, 2) north/east metres of every vehicle at time t."""
    return VEHICLES[:, :2] + VEHICLES[:, 2:] * t_s


@dataclass
class FrameResult:
    t_s: float
    truth_ne_m: np.ndarray
    targets: list[GeoTarget]
    target_truth: list[int]
    """Truth vehicle index per target (-1 for clutter)."""
    tracks: list[Track]


@dataclass
class ScenarioResult:
    frames: list[FrameResult] = field(default_factory=list)

    def single_errors_m(self) -> np.ndarray:
        return np.array([
            np.hypot(*(np.asarray(tg.pos_ned_m[:2]) - f.truth_ne_m[v]))
            for f in self.frames for tg, v in zip(f.targets, f.target_truth, strict=True) if v >= 0
        ])

    def confirmed_track_errors_m(self, gate_m: float = 10.0) -> np.ndarray:
        errors = []
        for f in self.frames:
            for tr in f.tracks:
                if tr.state != "confirmed":
                    continue
                d = np.hypot(*(f.truth_ne_m - np.asarray(tr.pos_ned_m)).T)
                if d.min() < gate_m:
                    errors.append(d.min())
        return np.array(errors)


def measured_state(t_rep_s: float, rng: np.random.Generator, sigma_att_deg: float,
                   sigma_alt_m: float, att_bias_rotvec: np.ndarray | None = None) -> VehicleState:
    pos = uav_position_ned(t_rep_s)
    pos[2] += rng.normal(0.0, sigma_alt_m)
    q_true = Rotation.from_quat(quat_from_euler_deg(*uav_attitude_deg(t_rep_s)), scalar_first=True)
    err = rng.normal(0.0, np.radians(sigma_att_deg), 3)
    if att_bias_rotvec is not None:
        err = err + att_bias_rotvec
    q_meas = q_true * Rotation.from_rotvec(err)
    lat, lon, h = pymap3d.ned2geodetic(pos[0], pos[1], pos[2], LAT0, LON0, HOME_AMSL)
    q = q_meas.as_quat(canonical=True, scalar_first=True)
    return VehicleState(
        t_boot_ms=t_rep_s * 1000.0,
        lat_deg=float(lat), lon_deg=float(lon), alt_amsl_m=float(h), alt_rel_home_m=float(h) - HOME_AMSL,
        vel_ned_m_s=(UAV_SPEED_M_S, 0.0, 0.0),
        q_ned_frd=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
        home_alt_amsl_m=HOME_AMSL,
    )


def run_scenario(duration_s: float = 20.0, rate_hz: float = 10.0, seed: int = 0, sigma_att_deg: float = 0.5,
                 sigma_alt_m: float = 1.0, sigma_timing_ms: float = 10.0, recall: float = 0.9,
                 clutter_per_frame: float = 0.2, att_bias_deg: float = 0.0) -> ScenarioResult:
    """``att_bias_deg``: a constant attitude error (1-sigma per axis, drawn once) on top of the white
    per-frame noise; it cannot be filtered out, unlike the white part."""
    rng = np.random.default_rng(seed)
    bias = rng.normal(0.0, np.radians(att_bias_deg), 3) if att_bias_deg > 0 else None
    geo_settings = GeoSettings(mount_pitch_deg=-65.0, sigma_attitude_deg=sigma_att_deg, sigma_altitude_m=sigma_alt_m,
                               sigma_timing_ms=sigma_timing_ms, box_anchor="centroid",
                               target_height_m=VEHICLE_HEIGHT_M,
                               flat_ground_sigma_m=0.0)  # this world IS flat: no unknown relief to allow for
    geo = Geolocator(geo_settings, origin=ORIGIN)
    tracker = Tracker(TrackerSettings())
    camera = geo.camera
    result = ScenarioResult()
    for k in range(int(duration_s * rate_hz)):
        t_s = k / rate_hz
        truth = vehicle_positions(t_s)
        q_true = quat_from_euler_deg(*uav_attitude_deg(t_s))
        centres = np.column_stack([truth, np.full(len(truth), -VEHICLE_HEIGHT_M / 2.0)])
        uv, _ = camera.project_ned(centres, uav_position_ned(t_s), q_true)
        visible = camera.in_image(uv) & (rng.random(len(truth)) < recall)
        dets: list[Detection] = []
        det_truth: list[int] = []
        for v in np.flatnonzero(visible):
            c = uv[v] + rng.normal(0.0, 1.0, 2)
            dets.append(Detection((c[0] - 8, c[1] - 5, c[0] + 8, c[1] + 5), float(rng.uniform(0.55, 0.99))))
            det_truth.append(int(v))
        for _ in range(rng.poisson(clutter_per_frame)):
            c = rng.uniform([0, 0], [390, 300])
            dets.append(Detection((c[0] - 8, c[1] - 5, c[0] + 8, c[1] + 5), float(rng.uniform(0.2, 0.6))))
            det_truth.append(-1)
        t_rep_s = t_s + rng.normal(0.0, sigma_timing_ms / 1000.0)
        state = measured_state(t_rep_s, rng, sigma_att_deg, sigma_alt_m, bias)
        targets, _rejected = geo.locate_all(dets, state)
        truth_of = {id(d): v for d, v in zip(dets, det_truth, strict=True)}
        kept = [truth_of[id(tg.detection)] for tg in targets]
        tracks = tracker.update(targets, state.t_boot_ms, footprint=geo.footprint(state))
        result.frames.append(FrameResult(t_s, truth, targets, kept, tracks))
    return result
