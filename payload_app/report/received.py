"""Decoding of received report messages into one ground-side record type.

:func:`decode_report` understands PAYLOAD_TRACK_REPORT (every track), CAMERA_TRACKING_GEO_STATUS
(the primary track), ADSB_VEHICLE (the mirror) and CAMERA_IMAGE_CAPTURED (geotagged frames).
Positions WGS84 degrees, altitudes AMSL m, velocities NED m/s; ``t_unix_s`` is the report's UTC
time when it carries one, else the local receive time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

TRACK_STATES = {0: "new", 1: "updated", 2: "coasting", 3: "lost"}
COASTING_FLAG = 8


@dataclass(frozen=True)
class ReceivedReport:
    """One decoded report. ``track_id`` is None for the anonymous primary-track and image messages."""

    msg_type: str
    track_id: int | None
    t_unix_s: float
    t_rx_unix_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    h_acc_m: float
    vel_n_m_s: float
    vel_e_m_s: float
    state: str
    confidence: float
    class_id: int
    system_id: int
    component_id: int

    @property
    def speed_m_s(self) -> float:
        return math.hypot(self.vel_n_m_s, self.vel_e_m_s) if math.isfinite(self.vel_n_m_s) else math.nan


def decode_report(msg: Any, *, t_rx_unix_s: float | None = None) -> ReceivedReport | None:
    """A :class:`ReceivedReport` for a report message, None for any other message."""
    rx = time.time() if t_rx_unix_s is None else t_rx_unix_s
    kind = msg.get_type()
    common = {"msg_type": kind, "t_rx_unix_s": rx, "system_id": msg.get_srcSystem(),
              "component_id": msg.get_srcComponent()}
    if kind == "PAYLOAD_TRACK_REPORT":
        return ReceivedReport(
            track_id=int(msg.track_id), t_unix_s=msg.time_utc_us / 1e6 if msg.time_utc_us else rx,
            lat_deg=msg.lat / 1e7, lon_deg=msg.lon / 1e7, alt_amsl_m=float(msg.alt), h_acc_m=float(msg.h_acc),
            vel_n_m_s=float(msg.vn), vel_e_m_s=float(msg.ve), state=TRACK_STATES.get(int(msg.state), "unknown"),
            confidence=float(msg.confidence), class_id=int(msg.class_id), **common,
        )
    if kind == "CAMERA_TRACKING_GEO_STATUS":
        if not msg.tracking_status & 1:  # IDLE: no target
            return None
        return ReceivedReport(
            track_id=None, t_unix_s=rx, lat_deg=msg.lat / 1e7, lon_deg=msg.lon / 1e7, alt_amsl_m=float(msg.alt),
            h_acc_m=float(msg.h_acc), vel_n_m_s=float(msg.vel_n), vel_e_m_s=float(msg.vel_e),
            state="coasting" if msg.tracking_status & COASTING_FLAG else "active", confidence=math.nan,
            class_id=0, **common,
        )
    if kind == "ADSB_VEHICLE":
        hdg = math.radians(msg.heading / 100.0)
        speed = msg.hor_velocity / 100.0
        return ReceivedReport(
            track_id=int(msg.ICAO_address), t_unix_s=rx, lat_deg=msg.lat / 1e7, lon_deg=msg.lon / 1e7,
            alt_amsl_m=msg.altitude / 1000.0, h_acc_m=math.nan, vel_n_m_s=speed * math.cos(hdg),
            vel_e_m_s=speed * math.sin(hdg), state="adsb", confidence=math.nan, class_id=0, **common,
        )
    if kind == "CAMERA_IMAGE_CAPTURED":
        return ReceivedReport(
            track_id=None, t_unix_s=msg.time_utc / 1e6 if msg.time_utc else rx, lat_deg=msg.lat / 1e7,
            lon_deg=msg.lon / 1e7, alt_amsl_m=msg.alt / 1000.0, h_acc_m=math.nan, vel_n_m_s=math.nan,
            vel_e_m_s=math.nan, state=f"image {msg.image_index}", confidence=math.nan, class_id=0, **common,
        )
    return None


def reports_geojson(reports: Iterable[ReceivedReport]) -> dict[str, Any]:
    """FeatureCollection: one Point (lon, lat, alt AMSL m) per report, properties ``msg_type``,
    ``track_id``, ``t_unix_s``, ``t_rx_unix_s``, ``h_acc_m``, ``state``, ``vel_n_m_s``, ``vel_e_m_s``,
    ``confidence``, ``class_id`` (non-finite numbers as null). The form of ``reports.geojson``."""

    def num(v: float) -> float | None:
        return v if math.isfinite(v) else None

    features = [
        {
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": [r.lon_deg, r.lat_deg, num(r.alt_amsl_m)]},
            "properties": {
                "msg_type": r.msg_type, "track_id": r.track_id, "t_unix_s": r.t_unix_s,
                "t_rx_unix_s": r.t_rx_unix_s, "h_acc_m": num(r.h_acc_m), "state": r.state,
                "vel_n_m_s": num(r.vel_n_m_s), "vel_e_m_s": num(r.vel_e_m_s),
                "confidence": num(r.confidence), "class_id": r.class_id,
            },
        }
        for r in reports
    ]
    return {"type": "FeatureCollection", "features": features}
