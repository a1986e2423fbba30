"""Domain values -> MAVLink messages (pure functions; no I/O).

Every encoder takes the generated dialect module (``dialect``: the private ``payload_app``
dialect, which includes common.xml) and returns a pymavlink message object ready for
``MavlinkLink.send``. Units follow the MAVLink definitions: lat/lon degE7, ``alt`` AMSL (float m
or int mm as the message defines), velocities NED m/s, times ``time_boot_ms`` (autopilot boot
clock) and ``time_utc`` in microseconds since the Unix epoch. Unknown floats are NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from types import ModuleType
from typing import Any

import numpy as np

from payload_app.types import FRAME_HEIGHT_PX, FRAME_WIDTH_PX, FrameSet, Track

NAN = float("nan")
INT32_MAX = 2**31 - 1
HEADER_BYTES = 10 + 2
"""MAVLink 2 header (10) plus checksum (2)."""
SIGNATURE_BYTES = 13


class TrackReportState(IntEnum):
    """``state`` field of PAYLOAD_TRACK_REPORT."""

    NEW = 0
    UPDATED = 1
    COASTING = 2
    LOST = 3


def wire_bytes(msg: Any, signed: bool = False) -> int:
    """Upper bound of the on-air size of ``msg`` in MAVLink 2 (bytes; payload not truncated)."""
    return HEADER_BYTES + int(type(msg).unpacker.size) + (SIGNATURE_BYTES if signed else 0)


def deg_e7(value_deg: float) -> int:
    """Degrees -> int32 degE7 (rounded); raises ValueError for non-finite or out-of-range input."""
    if not math.isfinite(value_deg) or abs(value_deg) > 180.0:
        raise ValueError(f"coordinate {value_deg!r} deg: must be finite and within [-180, 180]")
    return round(value_deg * 1e7)


def h_acc_m(cov_ne_m2: tuple[tuple[float, float], tuple[float, float]]) -> float:
    """1-sigma horizontal accuracy: square root of the largest eigenvalue of the NE covariance (m)."""
    eig = np.linalg.eigvalsh(np.asarray(cov_ne_m2, dtype=float))
    return float(math.sqrt(max(float(eig[-1]), 0.0)))


def utc_us(t_unix_s: float | None) -> int:
    return 0 if t_unix_s is None or not math.isfinite(t_unix_s) else int(t_unix_s * 1e6)


def boot_ms_u32(t_boot_ms: float | None) -> int:
    return 0 if t_boot_ms is None or not math.isfinite(t_boot_ms) else int(t_boot_ms) & 0xFFFFFFFF


def track_report_state(track: Track, first_report: bool) -> TrackReportState:
    """Map a tracker state (``confirmed``, ``coasting``, ``lost``) to PAYLOAD_TRACK_REPORT ``state``."""
    if track.state == "lost":
        return TrackReportState.LOST
    if track.state == "coasting":
        return TrackReportState.COASTING
    if track.state == "confirmed":
        return TrackReportState.NEW if first_report else TrackReportState.UPDATED
    raise ValueError(f"track {track.track_id} state {track.state!r}: only confirmed, coasting or lost "
                     "tracks are reported")


def payload_track_report(
    dialect: ModuleType, track: Track, *, state: TrackReportState, t_unix_s: float | None
) -> Any:
    """PAYLOAD_TRACK_REPORT (private dialect) for one track."""
    return dialect.MAVLink_payload_track_report_message(
        time_boot_ms=boot_ms_u32(track.t_boot_ms),
        time_utc_us=utc_us(t_unix_s),
        track_id=track.track_id & 0xFFFFFFFF,
        class_id=max(0, min(255, track.class_id)),
        state=int(state),
        lat=deg_e7(track.lat_deg),
        lon=deg_e7(track.lon_deg),
        alt=float(track.alt_amsl_m),
        h_acc=h_acc_m(track.cov_ne_m2),
        v_acc=float(track.extra.get("v_acc_m", NAN)),
        vn=float(track.vel_ned_m_s[0]),
        ve=float(track.vel_ned_m_s[1]),
        vd=0.0,
        confidence=float(track.last_score),
        modalities=int(track.modalities) & 0xFF,
        hits=max(0, min(0xFFFF, track.hits)),
    )


def tracking_geo_status(
    dialect: ModuleType, track: Track | None, *, camera_device_id: int = 0, dist_m: float = NAN
) -> Any:
    """CAMERA_TRACKING_GEO_STATUS (276) for the primary track; IDLE when ``track`` is None.

    A coasting track (predicted, not seen) carries ACTIVE|COASTING.
    """
    if track is None:
        return dialect.MAVLink_camera_tracking_geo_status_message(
            tracking_status=dialect.CAMERA_TRACKING_STATUS_FLAGS_IDLE, lat=0, lon=0, alt=NAN, h_acc=NAN,
            v_acc=NAN, vel_n=NAN, vel_e=NAN, vel_d=NAN, vel_acc=NAN, dist=NAN, hdg=NAN, hdg_acc=NAN,
            camera_device_id=camera_device_id,
        )
    status = dialect.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    if track.state == "coasting":
        status |= dialect.CAMERA_TRACKING_STATUS_FLAGS_COASTING
    vel_acc = float(track.extra.get("vel_acc_m_s", NAN))
    return dialect.MAVLink_camera_tracking_geo_status_message(
        tracking_status=status, lat=deg_e7(track.lat_deg), lon=deg_e7(track.lon_deg),
        alt=float(track.alt_amsl_m), h_acc=h_acc_m(track.cov_ne_m2), v_acc=float(track.extra.get("v_acc_m", NAN)),
        vel_n=float(track.vel_ned_m_s[0]), vel_e=float(track.vel_ned_m_s[1]), vel_d=0.0, vel_acc=vel_acc,
        dist=float(dist_m), hdg=math.radians(track.heading_deg) if track.speed_m_s > 0.1 else NAN,
        hdg_acc=NAN, camera_device_id=camera_device_id,
    )


def tracking_image_status(dialect: ModuleType, track: Track | None, *, camera_device_id: int = 0) -> Any:
    """CAMERA_TRACKING_IMAGE_STATUS (275): the primary track's last box, normalized to [0, 1]."""
    box = None if track is None else track.last_box_xyxy_px
    if box is None:
        return dialect.MAVLink_camera_tracking_image_status_message(
            tracking_status=dialect.CAMERA_TRACKING_STATUS_FLAGS_IDLE,
            tracking_mode=dialect.CAMERA_TRACKING_MODE_NONE, target_data=0, point_x=NAN, point_y=NAN,
            radius=NAN, rec_top_x=NAN, rec_top_y=NAN, rec_bottom_x=NAN, rec_bottom_y=NAN,
            camera_device_id=camera_device_id,
        )
    assert track is not None
    x0, y0, x1, y1 = (float(v) for v in box)
    nx0, nx1 = (min(1.0, max(0.0, x / FRAME_WIDTH_PX)) for x in (x0, x1))
    ny0, ny1 = (min(1.0, max(0.0, y / FRAME_HEIGHT_PX)) for y in (y0, y1))
    status = dialect.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    if track.state == "coasting":
        status |= dialect.CAMERA_TRACKING_STATUS_FLAGS_COASTING
    return dialect.MAVLink_camera_tracking_image_status_message(
        tracking_status=status, tracking_mode=dialect.CAMERA_TRACKING_MODE_RECTANGLE,
        target_data=dialect.CAMERA_TRACKING_TARGET_DATA_IN_STATUS, point_x=(nx0 + nx1) / 2,
        point_y=(ny0 + ny1) / 2, radius=NAN, rec_top_x=nx0, rec_top_y=ny0, rec_bottom_x=nx1, rec_bottom_y=ny1,
        camera_device_id=camera_device_id,
    )


def camera_image_captured(
    dialect: ModuleType, frame_set: FrameSet, *, image_index: int, file_url: str = ""
) -> Any:
    """CAMERA_IMAGE_CAPTURED (263) geotagged with the frame set's interpolated pose.

    Without a pose (telemetry missing) position is 0 and ``capture_result`` is still 1 (the frames
    exist); ``q`` is the body attitude ``q_ned_frd`` (w, x, y, z) or NaNs when unknown.
    """
    s = frame_set.state
    if s is None:
        lat = lon = alt_mm = rel_mm = 0
        q = [NAN, NAN, NAN, NAN]
    else:
        lat, lon = deg_e7(s.lat_deg), deg_e7(s.lon_deg)
        alt_mm, rel_mm = round(s.alt_amsl_m * 1000), round(s.alt_rel_home_m * 1000)
        q = [float(v) for v in s.q_ned_frd]
    return dialect.MAVLink_camera_image_captured_message(
        time_boot_ms=boot_ms_u32(frame_set.t_boot_ms), time_utc=utc_us(frame_set.t_unix_s), camera_id=0,
        lat=lat, lon=lon, alt=alt_mm, relative_alt=rel_mm, q=q, image_index=image_index & 0x7FFFFFFF,
        capture_result=1, file_url=file_url.encode()[:205],
    )


@dataclass(frozen=True)
class GroundPoint:
    """A WGS84 point (degrees) with AMSL altitude in metres."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float


def camera_fov_status(
    dialect: ModuleType, frame_set: FrameSet, *, hfov_deg: float = NAN, vfov_deg: float = NAN,
    image_centre: GroundPoint | None = None, q_ned_cam: tuple[float, float, float, float] | None = None,
) -> Any | None:
    """CAMERA_FOV_STATUS (271), or None when the frame set has no pose.

    ``image_centre`` is where the optical axis meets the ground (INT32_MAX fields when unknown);
    ``q_ned_cam`` the camera attitude (defaults to the gimbal's, else the body's).
    """
    s = frame_set.state
    if s is None:
        return None
    centre = (
        (INT32_MAX, INT32_MAX, INT32_MAX) if image_centre is None
        else (deg_e7(image_centre.lat_deg), deg_e7(image_centre.lon_deg), round(image_centre.alt_amsl_m * 1000))
    )
    q = q_ned_cam or s.gimbal_q_ned_cam or s.q_ned_frd
    return dialect.MAVLink_camera_fov_status_message(
        time_boot_ms=boot_ms_u32(frame_set.t_boot_ms), lat_camera=deg_e7(s.lat_deg), lon_camera=deg_e7(s.lon_deg),
        alt_camera=round(s.alt_amsl_m * 1000), lat_image=centre[0], lon_image=centre[1], alt_image=centre[2],
        q=[float(v) for v in q], hfov=float(hfov_deg), vfov=float(vfov_deg), camera_device_id=0,
    )


def adsb_vehicle(dialect: ModuleType, track: Track, *, icao_address: int, tslc_s: int = 0) -> Any:
    """ADSB_VEHICLE mirror of a track for stock ground stations: SIMULATED flag, geometric altitude."""
    flags = (dialect.ADSB_FLAGS_VALID_COORDS | dialect.ADSB_FLAGS_VALID_ALTITUDE
             | dialect.ADSB_FLAGS_VALID_HEADING | dialect.ADSB_FLAGS_VALID_VELOCITY
             | dialect.ADSB_FLAGS_VALID_CALLSIGN | dialect.ADSB_FLAGS_SIMULATED)
    return dialect.MAVLink_adsb_vehicle_message(
        ICAO_address=icao_address & 0xFFFFFF, lat=deg_e7(track.lat_deg), lon=deg_e7(track.lon_deg),
        altitude_type=dialect.ADSB_ALTITUDE_TYPE_GEOMETRIC, altitude=round(track.alt_amsl_m * 1000),
        heading=round(track.heading_deg * 100) % 36000, hor_velocity=min(0xFFFF, int(track.speed_m_s * 100)),
        ver_velocity=0, callsign=f"TRK{track.track_id % 100000:05d}".encode(),
        emitter_type=dialect.ADSB_EMITTER_TYPE_SERVICE_SURFACE, tslc=max(0, min(255, tslc_s)), flags=flags,
        squawk=0,
    )


def statustext(dialect: ModuleType, text: str, *, severity: int, chunk_id: int = 0) -> list[Any]:
    """STATUSTEXT (253) messages for ``text``: one per 50 characters, chained by ``id``/``chunk_seq``."""
    data = text.encode("utf-8", errors="replace")
    chunks = [data[i:i + 50] for i in range(0, max(len(data), 1), 50)] or [b""]
    multi = len(chunks) > 1
    return [
        dialect.MAVLink_statustext_message(
            severity=severity, text=chunk, id=chunk_id if multi else 0, chunk_seq=i if multi else 0
        )
        for i, chunk in enumerate(chunks)
    ]
