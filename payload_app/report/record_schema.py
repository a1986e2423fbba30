"""Flight-record SQLite schema and the conversion of domain values to table rows.

Five tables, one row per item, all times kept in the time base they came in:

* ``frame_sets``: the interpolated vehicle pose of every assembled frame set (``t_boot_ms`` is
  autopilot boot time in ms, ``t_mono_ns`` local ``time.monotonic_ns()``; quaternion ``q_ned_frd``
  scalar first; velocity NED m/s; altitudes AMSL / above home in m) and the body rates about
  FRD (roll, pitch, yaw rate, rad/s; NULL when telemetry had none), with which geolocation widened
  its timing uncertainty in turns, so a reprocessing locates with the flight's uncertainty
  (since schema 3).
* ``detections``: detector boxes in common-plane pixels (x_min, y_min, x_max, y_max) with their
  geolocation when known (WGS84 degrees, AMSL m, horizontal accuracy m).
* ``tracks``: track snapshots (local NED metres, covariance m^2, WGS84 position); ``updated`` is 1
  when a detection was associated in that frame, and ``box_*_px`` is the box of the track's last
  associated detection (common-plane pixels): with the frame set's pose at the same ``t_boot_ms``
  this is what ``payload-app calibrate boresight`` needs (since schema 2).
* ``reports``: every report message sent (name, id, bytes on the wire, track id when it has one).
* ``mission_events``: every mission item the autopilot reports reached (``kind`` "item_reached",
  ``seq``) and every command the payload received (``kind`` "command": MAV_CMD, params as JSON,
  the sender's system/component id, ``source`` "mission" when the autopilot sent it for a mission
  item, else "ground station", the component that handled it and the MAV_RESULT).
"""

from __future__ import annotations

import math
import sqlite3
from collections.abc import Mapping
from typing import Any

from payload_app.types import Detection, FrameSet, GeoTarget, Modality, Track, VehicleState

SCHEMA_VERSION = 3

DDL: tuple[str, ...] = (
    """CREATE TABLE IF NOT EXISTS frame_sets (
        seq INTEGER NOT NULL, t_mono_ns INTEGER NOT NULL, t_boot_ms REAL, t_unix_s REAL,
        modalities INTEGER NOT NULL, lat_deg REAL, lon_deg REAL, alt_amsl_m REAL, alt_rel_home_m REAL,
        q_w REAL, q_x REAL, q_y REAL, q_z REAL, vel_n_m_s REAL, vel_e_m_s REAL, vel_d_m_s REAL,
        stale INTEGER, rate_roll_rad_s REAL, rate_pitch_rad_s REAL, rate_yaw_rad_s REAL)""",
    """CREATE TABLE IF NOT EXISTS detections (
        frame_seq INTEGER, t_boot_ms REAL, x_min_px REAL NOT NULL, y_min_px REAL NOT NULL,
        x_max_px REAL NOT NULL, y_max_px REAL NOT NULL, score REAL NOT NULL, class_id INTEGER NOT NULL,
        modalities INTEGER NOT NULL, lat_deg REAL, lon_deg REAL, alt_amsl_m REAL, h_acc_m REAL)""",
    """CREATE TABLE IF NOT EXISTS tracks (
        t_boot_ms REAL NOT NULL, track_id INTEGER NOT NULL, class_id INTEGER NOT NULL, state TEXT NOT NULL,
        lat_deg REAL NOT NULL, lon_deg REAL NOT NULL, alt_amsl_m REAL NOT NULL, north_m REAL, east_m REAL,
        vel_n_m_s REAL, vel_e_m_s REAL, cov_nn_m2 REAL, cov_ne_m2 REAL, cov_ee_m2 REAL,
        best_score REAL, last_score REAL, hits INTEGER, modalities INTEGER, updated INTEGER,
        box_x_min_px REAL, box_y_min_px REAL, box_x_max_px REAL, box_y_max_px REAL)""",
    """CREATE TABLE IF NOT EXISTS reports (
        t_mono_ns INTEGER NOT NULL, t_unix_s REAL NOT NULL, msg_name TEXT NOT NULL, msg_id INTEGER NOT NULL,
        n_bytes INTEGER NOT NULL, track_id INTEGER)""",
    """CREATE TABLE IF NOT EXISTS mission_events (
        t_mono_ns INTEGER NOT NULL, t_unix_s REAL NOT NULL, kind TEXT NOT NULL, seq INTEGER, command INTEGER,
        params TEXT, source_system INTEGER, source_component INTEGER, source TEXT, component INTEGER,
        result INTEGER)""",
    "CREATE INDEX IF NOT EXISTS tracks_by_id ON tracks (track_id, t_boot_ms)",
)

COLUMNS: dict[str, int] = {"frame_sets": 20, "detections": 13, "tracks": 23, "reports": 6, "mission_events": 11}
"""Number of columns of each table (the row tuples below match them)."""


def insert_sql(table: str) -> str:
    if table not in COLUMNS:
        raise ValueError(f"unknown flight-record table {table!r}; allowed: {', '.join(COLUMNS)}")
    return f"INSERT INTO {table} VALUES ({', '.join('?' * COLUMNS[table])})"


def _f(value: Any) -> float | None:
    """A float column value (numpy scalars included); None stays None."""
    return None if value is None else float(value)


def _i(value: Any) -> int | None:
    return None if value is None else int(value)


ADDED_COLUMNS: dict[str, tuple[str, ...]] = {
    "frame_sets": ("rate_roll_rad_s REAL", "rate_pitch_rad_s REAL", "rate_yaw_rad_s REAL"),
}
"""Columns appended since schema 2, per table: a record of an older schema that is opened to be
written gets them added (``ALTER TABLE ... ADD COLUMN``; NULL in its older rows)."""

_RATE_COLUMNS = ("rate_roll_rad_s", "rate_pitch_rad_s", "rate_yaw_rad_s")


def frame_set_row(frame_set: FrameSet) -> tuple[Any, ...]:
    s = frame_set.state
    pose: tuple[Any, ...] = (None,) * 15
    if s is not None:
        rates = s.rate_frd_rad_s if s.rate_frd_rad_s is not None else (None,) * 3
        pose = (*map(_f, (s.lat_deg, s.lon_deg, s.alt_amsl_m, s.alt_rel_home_m, *s.q_ned_frd, *s.vel_ned_m_s)),
                int(s.stale), *map(_f, rates))
    return (_i(frame_set.seq), _i(frame_set.t_mono_ns), _f(frame_set.t_boot_ms), _f(frame_set.t_unix_s),
            int(frame_set.modalities), *pose)


_POSE_COLUMNS = ("t_boot_ms", "lat_deg", "lon_deg", "alt_amsl_m", "alt_rel_home_m", "q_w", "q_x", "q_y", "q_z",
                 "vel_n_m_s", "vel_e_m_s", "vel_d_m_s")


def pose_from_row(row: sqlite3.Row | Mapping[str, Any]) -> VehicleState | None:
    """The recorded pose of a ``frame_sets`` row (the inverse of :func:`frame_set_row`'s pose part);
    None where any of its values is missing or not finite. Only what the record keeps comes back
    (no home altitude, gimbal or range to ground; body rates from schema 3 on, where the flight
    had them)."""
    values = [row[k] for k in _POSE_COLUMNS]
    if not all(v is not None and math.isfinite(v) for v in values):
        return None
    t, lat, lon, alt, rel, qw, qx, qy, qz, vn, ve, vd = map(float, values)
    keys = row.keys()
    rates = [row[k] for k in _RATE_COLUMNS if k in keys]
    rate = None
    if len(rates) == 3 and all(v is not None and math.isfinite(v) for v in rates):
        rate = (float(rates[0]), float(rates[1]), float(rates[2]))
    return VehicleState(t_boot_ms=t, lat_deg=lat, lon_deg=lon, alt_amsl_m=alt, alt_rel_home_m=rel,
                        vel_ned_m_s=(vn, ve, vd), q_ned_frd=(qw, qx, qy, qz), stale=bool(row["stale"]),
                        rate_frd_rad_s=rate)


def detection_from_row(row: sqlite3.Row | Mapping[str, Any]) -> Detection:
    """The detector output of a ``detections`` row (box, score, class, modalities; not its geolocation)."""
    box = (float(row["x_min_px"]), float(row["y_min_px"]), float(row["x_max_px"]), float(row["y_max_px"]))
    return Detection(box, float(row["score"]), int(row["class_id"]), Modality(int(row["modalities"])))


def detection_row(item: Detection | GeoTarget, frame_seq: int | None, t_boot_ms: float | None) -> tuple[Any, ...]:
    det = item.detection if isinstance(item, GeoTarget) else item
    geo: tuple[Any, ...] = (None, None, None, None)
    if isinstance(item, GeoTarget):
        geo = tuple(map(_f, (item.lat_deg, item.lon_deg, item.alt_amsl_m, item.h_acc_m)))
        t_boot_ms = item.t_boot_ms if t_boot_ms is None else t_boot_ms
    return (_i(frame_seq), _f(t_boot_ms), *map(_f, det.box_xyxy_px), _f(det.score), _i(det.class_id),
            int(det.modalities), *geo)


def track_row(track: Track) -> tuple[Any, ...]:
    (cnn, cne), (_, cee) = track.cov_ne_m2
    return (_f(track.t_boot_ms), _i(track.track_id), _i(track.class_id), str(track.state),
            *map(_f, (track.lat_deg, track.lon_deg, track.alt_amsl_m, track.pos_ned_m[0], track.pos_ned_m[1],
                      track.vel_ned_m_s[0], track.vel_ned_m_s[1], cnn, cne, cee, track.best_score,
                      track.last_score)),
            _i(track.hits), int(track.modalities), _i(track.extra.get("updated")),
            *map(_f, track.last_box_xyxy_px if track.last_box_xyxy_px is not None else (None,) * 4))


def report_row(t_mono_ns: int, t_unix_s: float, msg_name: str, msg_id: int, n_bytes: int,
               track_id: int | None) -> tuple[Any, ...]:
    return (int(t_mono_ns), float(t_unix_s), str(msg_name), int(msg_id), int(n_bytes), _i(track_id))


def mission_event_row(t_mono_ns: int, t_unix_s: float, kind: str, seq: int | None, command: int | None,
                      params_json: str | None, source_system: int | None, source_component: int | None,
                      source: str | None, component: int | None, result: int | None) -> tuple[Any, ...]:
    return (int(t_mono_ns), float(t_unix_s), str(kind), _i(seq), _i(command), params_json, _i(source_system),
            _i(source_component), source, _i(component), _i(result))
