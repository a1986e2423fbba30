"""A flight record's sightings for ``calibrate boresight``, the boresight file, and their errors.

Data (flight record schema 2, :mod:`payload_app.report.record_schema`): every ``tracks`` row
with ``updated = 1`` is one sighting: the box of the detection associated in that frame and the
frame set's recorded pose (same ``t_boot_ms``). A fixed mount is assumed (gimbal attitudes are
not recorded). The boresight file (JSON, written by :mod:`payload_app.geo.boresight`) holds the
four values of :data:`PARAM_NAMES` for the ``[geo]`` keys of the same names; ``geo.boresight_file``
applies it (:func:`read_boresight_file`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sqlite3
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from payload_app.geo.settings import GeoSettings
from payload_app.report.record_schema import pose_from_row
from payload_app.types import Detection, VehicleState

PARAM_NAMES = ("boresight_roll_deg", "boresight_pitch_deg", "boresight_yaw_deg", "exposure_latency_ms")
"""The calibrated values, in the order of the estimator's parameter vector (deg, deg, deg, ms)."""



class BoresightError(ValueError):
    """A record (or boresight file) that cannot be used; the message names the file and what is missing."""


def read_boresight_file(path: Path) -> dict[str, float]:
    """The four calibrated values of a ``calibrate boresight`` JSON file (ValueError naming file and key)."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"boresight_file {path}: file not found") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"boresight_file {path}: not readable JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise ValueError(f"boresight_file {path}: expected a JSON object with {', '.join(PARAM_NAMES)}")
    out: dict[str, float] = {}
    for name in PARAM_NAMES:
        value = doc.get(name)
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ValueError(f"boresight_file {path}: {name} = {value!r}: needs a finite number")
        out[name] = float(value)
    return out


@dataclass(frozen=True)
class Sightings:
    """``frame`` (N,) index into ``states``, ``track_id`` (N,), ``uv_px`` (N, 2), ``t_s`` (N,) boot time."""

    states: list[VehicleState]
    frame: np.ndarray
    track_id: np.ndarray
    uv_px: np.ndarray
    t_s: np.ndarray
    point_height_m: float

    def __len__(self) -> int:
        return len(self.frame)


def _connect(session_dir: Path) -> sqlite3.Connection:
    db_path = Path(session_dir) / "record.sqlite"
    if not Path(session_dir).is_dir():
        raise BoresightError(f"{session_dir}: no such session directory (give DIR/state/sessions/<session>)")
    if not db_path.is_file():
        raise BoresightError(f"{db_path}: no flight record in this session directory")
    try:
        db = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True)
        db.row_factory = sqlite3.Row
        db.execute("SELECT count(*) FROM frame_sets").fetchone()
    except sqlite3.Error as exc:
        raise BoresightError(f"{db_path}: not a readable flight record: {exc}") from None
    return db


def load_sightings(session_dir: Path, settings: GeoSettings) -> Sightings:
    """Every associated detection of the record with its frame's pose (see the module doc)."""
    from payload_app.geo.geolocate import Geolocator

    db = _connect(session_dir)
    try:
        cols = {r["name"] for r in db.execute("PRAGMA table_info(tracks)")}
        needed = {"updated", "box_x_min_px", "box_y_min_px", "box_x_max_px", "box_y_max_px"}
        if not needed <= cols:
            lacking = ", ".join(sorted(needed - cols))
            raise BoresightError(f"{Path(session_dir) / 'record.sqlite'}: tracks lack {lacking} (recorded before "
                                 "flight-record schema 2); fly with this version to calibrate")
        frames = db.execute("SELECT * FROM frame_sets WHERE t_boot_ms IS NOT NULL ORDER BY t_boot_ms").fetchall()
        rows = db.execute(
            "SELECT t_boot_ms, track_id, box_x_min_px, box_y_min_px, box_x_max_px, box_y_max_px FROM tracks "
            "WHERE updated = 1 AND box_x_min_px IS NOT NULL AND state IN ('tentative', 'confirmed') "
            "ORDER BY t_boot_ms").fetchall()
    except sqlite3.Error as exc:
        raise BoresightError(f"{Path(session_dir) / 'record.sqlite'}: not a readable flight record: {exc}") from None
    finally:
        db.close()
    states: list[VehicleState] = []
    index: dict[float, int] = {}
    for f in frames:
        state = pose_from_row(f)
        if state is None or state.stale:
            continue
        index[round(state.t_boot_ms, 3)] = len(states)
        states.append(dataclasses.replace(state, stale=False))
    anchor = Geolocator(settings)
    frame, tids, uvs, ts = [], [], [], []
    for r in rows:
        k = index.get(round(float(r["t_boot_ms"]), 3))
        if k is None:
            continue
        box = (r["box_x_min_px"], r["box_y_min_px"], r["box_x_max_px"], r["box_y_max_px"])
        uv, _ = anchor.anchor_pixel(Detection(box, 1.0))
        frame.append(k)
        tids.append(int(r["track_id"]))
        uvs.append(uv)
        ts.append(float(r["t_boot_ms"]) / 1000.0)
    if not frame:
        raise BoresightError(f"{Path(session_dir) / 'record.sqlite'}: no associated detections with a pose "
                             f"({len(rows)} track updates, {len(states)} posed frame sets)")
    _, height_m = anchor.anchor_pixel(Detection((0.0, 0.0, 1.0, 1.0), 1.0))
    return Sightings(states, np.array(frame), np.array(tids), np.array(uvs, dtype=float).reshape(-1, 2),
                     np.array(ts), height_m)


def record_geo_settings(session_dir: Path) -> GeoSettings | None:
    """The ``[geo]`` settings the record was flown with (its manifest's ``config.geo``, with the
    boresight file's values already in and the file itself dropped); None when the manifest has none.
    Raises :class:`BoresightError` when they no longer validate (e.g. its terrain file is gone)."""
    from pydantic import ValidationError

    from payload_app.report.store import MANIFEST_NAME, flown_config

    path = Path(session_dir) / MANIFEST_NAME
    geo = (flown_config(session_dir) or {}).get("geo")
    if not isinstance(geo, dict):
        return None
    try:
        return GeoSettings(**{**geo, "boresight_file": None})
    except (ValidationError, ValueError, TypeError) as exc:
        raise BoresightError(f"{path}: the [geo] settings it was flown with do not load here ({exc}); give the "
                             "profile with --config") from None
