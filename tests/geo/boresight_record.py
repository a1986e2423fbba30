"""A deterministic synthetic flight record with a known camera misalignment and exposure latency.

The aircraft flies four straight 400 m legs at 100 m above home (west->east, east->west,
south->north, north->south) at different, slowly varying speeds, so the parked vehicles near the
legs are seen from opposite headings and at different speeds. Pixels come from the project's own
camera model with the true boresight (nominal + misalignment) at the true exposure pose (the
stamped pose moved by ``velocity x latency``); the record stores the stamped poses, as flown.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from payload_app.geo.build import build_camera
from payload_app.geo.camera import CameraModel
from payload_app.geo.frames import GeoOrigin, ned_to_geodetic, quat_from_euler_deg
from payload_app.geo.settings import GeoSettings
from payload_app.report.settings import ReportSettings
from payload_app.report.store import SessionStore
from payload_app.types import Detection, FrameSet, VehicleState
from tests.report.factories import make_track

ORIGIN = GeoOrigin(47.3977, 8.5456, 488.0)
AGL_M = 100.0
FRAME_HZ = 2.0
LEGS = (  # start (n, e), heading deg, mean speed m/s
    ((0.0, -200.0), 90.0, 8.0), ((0.0, 200.0), 270.0, 14.0),
    ((-200.0, 0.0), 0.0, 11.0), ((200.0, 0.0), 180.0, 6.0),
)


def sitl_like_geo() -> GeoSettings:
    """The SITL camera (40 deg horizontal FOV, 20 deg ahead of nadir) and timing sigma (config/sitl.toml)."""
    return GeoSettings(hfov_deg=40.0, mount_pitch_deg=-70.0, sigma_timing_ms=25.0)


def _parked(rng: np.random.Generator, n_parked: int) -> np.ndarray:
    """(n_parked, 2) north/east m of parked vehicles beside the legs (the first draws of ``rng``)."""
    along = np.linspace(-150.0, 150.0, n_parked) + rng.uniform(-3.0, 3.0, n_parked)  # about 20 m apart
    side = rng.uniform(-20.0, 20.0, n_parked)
    pairs = enumerate(zip(along, side, strict=True))
    return np.array([(s, a) if k % 2 else (a, s) for k, (a, s) in pairs])  # beside E-W / N-S legs


def parked_ne_m(seed: int = 0, n_parked: int = 16) -> np.ndarray:
    """The parked vehicles of :func:`write_record` with this ``seed`` and ``n_parked`` (north/east m from ORIGIN)."""
    return _parked(np.random.default_rng(seed), n_parked)


def write_record(session_dir: Path, settings: GeoSettings, misalignment_deg: tuple[float, float, float],
                 latency_ms: float, *, seed: int = 0, pixel_noise_px: float = 0.3,
                 legs: tuple[tuple[tuple[float, float], float, float], ...] = LEGS,
                 speed_variation: float = 0.25, attitude_noise_deg: float = 0.0, n_parked: int = 16,
                 leg_misalignment_deg: tuple[tuple[float, float, float], ...] | None = None,
                 detections: bool = False) -> int:
    """Fly the legs and write ``session_dir/record.sqlite``; returns the number of sightings.

    ``attitude_noise_deg``: white noise per axis on the recorded (not the true) attitude;
    ``leg_misalignment_deg``: a misalignment per leg instead (a camera that shifts in its mount);
    ``detections``: record each sighting's box as a detection too (score 0.9), as the pipeline does.
    The parked vehicles are :func:`parked_ne_m` of the same ``seed`` and ``n_parked``."""
    rng = np.random.default_rng(seed)
    nominal = build_camera(settings)
    m = nominal.mount

    def camera_with(mis: tuple[float, float, float]) -> CameraModel:
        return CameraModel(nominal.intrinsics, dataclasses.replace(
            m, boresight_roll_deg=m.boresight_roll_deg + mis[0], boresight_pitch_deg=m.boresight_pitch_deg + mis[1],
            boresight_yaw_deg=m.boresight_yaw_deg + mis[2]))

    cameras = [camera_with(leg_misalignment_deg[k] if leg_misalignment_deg else misalignment_deg)
               for k in range(len(legs))]
    parked = _parked(rng, n_parked)
    centre_down_m = -settings.target_height_m / 2.0  # the box centre's 3-D point
    store = SessionStore(ReportSettings(), session_dir).open()
    n_sightings, seq, t_s, next_id = 0, 0, 0.0, 1
    for leg, ((n0, e0), hdg_deg, speed) in enumerate(legs):
        true_camera = cameras[leg]
        hdg = np.radians(hdg_deg)
        direction = np.array([np.cos(hdg), np.sin(hdg)])
        s_m, ids = 0.0, {}
        while s_m < 400.0:
            v = speed * (1.0 + speed_variation * np.sin(0.15 * t_s + leg))
            pos = np.array([n0, e0]) + s_m * direction
            vel = np.array([*(v * direction), 0.0])
            roll = 2.0 * np.sin(0.3 * t_s)  # a little wobble keeps the attitude honest
            q = tuple(float(c) for c in quat_from_euler_deg(roll, 1.0, hdg_deg))
            veh_ned = np.array([pos[0], pos[1], -AGL_M])
            lat, lon, alt = ned_to_geodetic(veh_ned, ORIGIN)
            t_boot_ms = 10_000.0 + 1000.0 * t_s
            told = np.array([roll, 1.0, hdg_deg]) + attitude_noise_deg * rng.normal(size=3)
            q_told = tuple(float(c) for c in quat_from_euler_deg(*told))
            state = VehicleState(t_boot_ms=t_boot_ms, lat_deg=float(lat), lon_deg=float(lon), alt_amsl_m=float(alt),
                                 alt_rel_home_m=AGL_M, vel_ned_m_s=(float(vel[0]), float(vel[1]), 0.0),
                                 q_ned_frd=q_told)
            store.record_frame_set(FrameSet(seq=seq, t_mono_ns=seq * 500_000_000, image=np.zeros((2, 2, 5), np.uint8),
                                            t_boot_ms=t_boot_ms, t_unix_s=1_765_000_000.0 + t_s, state=state))
            exposed = veh_ned + vel * latency_ms / 1000.0
            cam = true_camera.camera_position_ned(exposed, q)
            pts = np.column_stack([parked, np.full(len(parked), centre_down_m)])
            uv, front = true_camera.project_ned(pts, cam, q)
            seen = front & np.isfinite(uv).all(axis=1)
            seen[seen] = true_camera.in_image(uv[seen])
            tracks, boxes = [], []
            for k in np.flatnonzero(seen):
                u, w = uv[k] + rng.normal(0.0, pixel_noise_px, 2)
                if k not in ids:
                    ids[k], next_id = next_id, next_id + 1
                box = (float(u - 8), float(w - 5), float(u + 8), float(w + 5))
                boxes.append(Detection(box, 0.9))
                tracks.append(dataclasses.replace(make_track(ids[k], t_boot_ms=t_boot_ms), last_box_xyxy_px=box,
                                                  extra={"updated": 1.0}))
            if detections:
                store.record_detections(boxes, frame_seq=seq, t_boot_ms=t_boot_ms)
            store.record_tracks(tracks)
            n_sightings += len(tracks)
            seq += 1
            t_s += 1.0 / FRAME_HZ
            s_m += v / FRAME_HZ
    store.close()
    return n_sightings
