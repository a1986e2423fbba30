"""Domain values for report and control tests (deterministic)."""

from __future__ import annotations

import numpy as np

from payload_app.types import FrameSet, Modality, Track, VehicleState

LAT0_DEG, LON0_DEG, ALT0_M = 47.397742, 8.545594, 488.0


def make_track(track_id: int, *, state: str = "confirmed", t_boot_ms: float = 10_000.0, north_m: float = 0.0,
               east_m: float = 0.0, hits: int = 5, score: float = 0.8) -> Track:
    lat = LAT0_DEG + north_m / 111_320.0
    lon = LON0_DEG + east_m / (111_320.0 * np.cos(np.radians(LAT0_DEG)))
    return Track(
        track_id=track_id, class_id=1, state=state, t_boot_ms=t_boot_ms, pos_ned_m=(north_m, east_m),
        cov_ne_m2=((4.0, 0.5), (0.5, 2.25)), vel_ned_m_s=(3.0, 4.0), lat_deg=float(lat), lon_deg=float(lon),
        alt_amsl_m=ALT0_M, best_score=score, last_score=score * 0.9, hits=hits,
        modalities=Modality.RGB | Modality.THERMAL, first_seen_boot_ms=t_boot_ms - 2000,
        last_seen_boot_ms=t_boot_ms, last_box_xyxy_px=(100.0, 120.0, 140.0, 150.0),
    )


def make_state(t_boot_ms: float = 10_000.0) -> VehicleState:
    return VehicleState(
        t_boot_ms=t_boot_ms, lat_deg=LAT0_DEG, lon_deg=LON0_DEG, alt_amsl_m=ALT0_M + 100.0, alt_rel_home_m=100.0,
        vel_ned_m_s=(5.0, 0.0, 0.0), q_ned_frd=(0.9238795, 0.0, 0.0, 0.3826834), home_alt_amsl_m=ALT0_M,
    )


def make_frame_set(seq: int, *, with_pose: bool = True) -> FrameSet:
    t_boot_ms = 10_000.0 + 100.0 * seq
    return FrameSet(
        seq=seq, t_mono_ns=1_000_000_000 + seq * 100_000_000, image=np.zeros((301, 391, 5), np.uint8),
        t_boot_ms=t_boot_ms, t_unix_s=1_765_000_000.0 + seq * 0.1,
        state=make_state(t_boot_ms) if with_pose else None,
    )
