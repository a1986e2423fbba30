"""The files of a scored run: truth, reports, detections and detection intervals, read into point series.

Inputs in the run directory (GeoJSON FeatureCollections of Point features, coordinates
``[lon_deg, lat_deg(, alt_m)]``):

* ``truth.geojson``: one point per vehicle per frame time, properties ``vehicle_id``, ``t_unix_s``
  and ``visible`` (in view and labelled; a feature without it counts as visible, so files that
  list only visible vehicles still work). The simulator lists every vehicle within the camera
  footprint plus a margin, so truth also says where vehicles out of view really were;
* ``reports.geojson``: one point per received report, properties ``track_id``, ``t_unix_s``,
  ``state`` and ``h_acc_m`` (1-sigma, optional). When features carry ``msg_type``, only
  ``PAYLOAD_TRACK_REPORT`` is scored; features without a track id and final ``lost`` reports are
  skipped. ``coasting`` reports (predictions without a detection) are scored apart from the
  *observed* ones (every other state: ``new``, ``updated``, ``confirmed``...);
* ``detections.geojson`` (optional): single geolocated detections, property ``t_unix_s``;
* ``detection_intervals.json`` (optional): ``{"intervals_unix_s": [[on, off], ...]}``, when the
  payload's detection was switched on (``off`` null: still on at the end), from the flight record
  (:mod:`payload_app.report.mission_log`). When present, truth counts only inside these intervals:
  a vehicle seen while the pilot or the mission had detection switched off (climb-out, transit,
  the way home) is not something the payload was asked to report. Frame sets the payload dropped
  while detection was on still count.

Positions are compared in a local north/east frame (pymap3d) about the first truth point.

Used by :mod:`payload_app.track.evaluate`; :class:`EvalInputError` names the file and feature of
anything that cannot be scored.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d

TRUTH_FILE = "truth.geojson"
REPORTS_FILE = "reports.geojson"
DETECTIONS_FILE = "detections.geojson"
INTERVALS_FILE = "detection_intervals.json"

REPORT_MSG_TYPE = "PAYLOAD_TRACK_REPORT"
SKIPPED_STATES = ("lost",)
COASTING_STATE = "coasting"


class EvalInputError(ValueError):
    """A run directory whose files cannot be scored; the message names file and feature."""


@dataclass(frozen=True)
class PointSeries:
    """Points of one file, time-ordered: ``t_unix_s`` (N,), ``ids`` (N,) vehicle or track id (-1 if
    none), ``ne_m`` (N, 2) local north/east metres, ``h_acc_m`` (N,) 1-sigma (NaN if not given),
    ``visible`` (N,) truth visibility (True elsewhere), ``coasting`` (N,) coasting reports."""

    t_unix_s: np.ndarray
    ids: np.ndarray
    ne_m: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    h_acc_m: np.ndarray
    visible: np.ndarray
    coasting: np.ndarray

    def __len__(self) -> int:
        return len(self.t_unix_s)

    def subset(self, mask: np.ndarray) -> PointSeries:
        return PointSeries(self.t_unix_s[mask], self.ids[mask], self.ne_m[mask], self.lat_deg[mask],
                           self.lon_deg[mask], self.h_acc_m[mask], self.visible[mask], self.coasting[mask])


@dataclass(frozen=True)
class RunData:
    truth: PointSeries
    reports: PointSeries
    """Observed and coasting track reports (``reports.coasting`` tells them apart)."""
    detections: PointSeries | None
    origin_lat_lon: tuple[float, float]
    intervals_unix_s: tuple[tuple[float, float], ...] | None = None
    """Detection-on intervals the truth was restricted to (None: all of it; see the module doc)."""

    @property
    def observed(self) -> PointSeries:
        return self.reports.subset(~self.reports.coasting)

    @property
    def coasting(self) -> PointSeries:
        return self.reports.subset(self.reports.coasting)


def _is_scored_report(props: dict[str, Any], msg_type: str) -> bool:
    return (props.get("msg_type", msg_type) == msg_type and props.get("track_id") is not None
            and props.get("state") not in SKIPPED_STATES)


def _float_or_nan(value: Any) -> float:
    return float("nan") if value is None else float(value)


_Raw = dict[str, np.ndarray]


def _read_features(path: Path, id_key: str | None, report_msg_type: str | None = None) -> _Raw:
    """Arrays ``t``, ``ids``, ``lat``, ``lon``, ``h_acc``, ``visible``, ``coasting`` of a file's Point
    features (reports filtered, see module doc)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise EvalInputError(f"{path}: file not found") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise EvalInputError(f"{path}: not readable GeoJSON: {exc}") from None
    features = doc.get("features") if isinstance(doc, dict) else None
    if not isinstance(features, list):
        raise EvalInputError(f"{path}: expected a FeatureCollection with a 'features' list")
    cols: dict[str, list[Any]] = {k: [] for k in ("t", "ids", "lat", "lon", "h_acc", "visible", "coasting")}
    for i, feat in enumerate(features):
        try:
            props = feat["properties"]
            if report_msg_type is not None and not _is_scored_report(props, report_msg_type):
                continue
            geom = feat["geometry"]
            if geom["type"] != "Point":
                raise EvalInputError(f"{path}: feature {i}: geometry {geom['type']!r}; only Point is scored")
            row = (float(props["t_unix_s"]), int(props[id_key]) if id_key is not None else -1,
                   float(geom["coordinates"][1]), float(geom["coordinates"][0]),
                   _float_or_nan(props.get("h_acc_m")), bool(props.get("visible", True)),
                   props.get("state") == COASTING_STATE)
        except (KeyError, TypeError, IndexError, ValueError) as exc:
            if isinstance(exc, EvalInputError):
                raise
            need = f"properties t_unix_s{', ' + id_key if id_key else ''} and Point coordinates"
            raise EvalInputError(f"{path}: feature {i}: missing or bad {exc}; needs {need}") from None
        for key, value in zip(cols, row, strict=True):
            cols[key].append(value)
    dtypes = {"ids": int, "visible": bool, "coasting": bool}
    return {k: np.array(v, dtype=dtypes.get(k, float)) for k, v in cols.items()}


def _series(raw: _Raw, lat0: float, lon0: float) -> PointSeries:
    lat, lon = raw["lat"], raw["lon"]
    n, e, _ = pymap3d.geodetic2ned(lat, lon, np.zeros_like(lat), lat0, lon0, 0.0)
    order = np.argsort(raw["t"], kind="stable")
    ne = np.column_stack([np.atleast_1d(n), np.atleast_1d(e)]).reshape(-1, 2)
    return PointSeries(raw["t"][order], raw["ids"][order], ne[order], lat[order], lon[order],
                       raw["h_acc"][order], raw["visible"][order], raw["coasting"][order])


def make_series(*, t_unix_s: np.ndarray, ids: np.ndarray, lat_deg: np.ndarray, lon_deg: np.ndarray,
                origin_lat_lon: tuple[float, float], h_acc_m: np.ndarray | None = None,
                visible: np.ndarray | None = None, coasting: np.ndarray | None = None) -> PointSeries:
    """A :class:`PointSeries` from arrays (N,) (e.g. reports decoded in memory instead of a GeoJSON
    file), in the local frame about ``origin_lat_lon``; missing columns get the file defaults."""
    n = len(t_unix_s)
    raw = {"t": np.asarray(t_unix_s, dtype=float), "ids": np.asarray(ids, dtype=int),
           "lat": np.asarray(lat_deg, dtype=float), "lon": np.asarray(lon_deg, dtype=float),
           "h_acc": np.full(n, np.nan) if h_acc_m is None else np.asarray(h_acc_m, dtype=float),
           "visible": np.ones(n, dtype=bool) if visible is None else np.asarray(visible, dtype=bool),
           "coasting": np.zeros(n, dtype=bool) if coasting is None else np.asarray(coasting, dtype=bool)}
    return _series(raw, *origin_lat_lon)


def write_intervals(path: str | Path, intervals_unix_s: Sequence[tuple[float, float | None]]) -> None:
    """``detection_intervals.json`` (module doc): ``(on, off)`` UNIX seconds, ``off`` None while still on."""
    doc = {"intervals_unix_s": [[float(on), None if off is None else float(off)] for on, off in intervals_unix_s]}
    Path(path).write_text(json.dumps(doc) + "\n", encoding="utf-8")


def read_intervals(path: Path) -> tuple[tuple[float, float], ...]:
    """The intervals of a ``detection_intervals.json`` (an open end as +inf); EvalInputError if malformed."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        out = tuple((float(on), math.inf if off is None else float(off)) for on, off in doc["intervals_unix_s"])
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise EvalInputError(f"{path}: expected {{\"intervals_unix_s\": [[on, off|null], ...]}}: {exc}") from None
    if any(not on <= off for on, off in out):
        raise EvalInputError(f"{path}: an interval ends before it starts")
    return out


def within_intervals(t_unix_s: np.ndarray, intervals_unix_s: Sequence[tuple[float, float]]) -> np.ndarray:
    """(N,) True where a time lies in one of the closed intervals."""
    t = np.asarray(t_unix_s, dtype=float)
    inside = np.zeros(t.shape, dtype=bool)
    for on, off in intervals_unix_s:
        inside |= (t >= on) & (t <= off)
    return inside


def restrict_truth(run: RunData, intervals_unix_s: Sequence[tuple[float, float]]) -> RunData:
    """The run with truth only inside the detection-on intervals (see the module doc)."""
    keep = within_intervals(run.truth.t_unix_s, intervals_unix_s)
    return dataclasses.replace(run, truth=run.truth.subset(keep), intervals_unix_s=tuple(intervals_unix_s))


def load_run(run_dir: str | Path, report_msg_type: str = REPORT_MSG_TYPE) -> RunData:
    """Read ``truth.geojson``, ``reports.geojson`` and the optional ``detections.geojson`` and
    ``detection_intervals.json`` (truth then restricted to those intervals)."""
    run = Path(run_dir)
    truth_raw = _read_features(run / TRUTH_FILE, "vehicle_id")
    if len(truth_raw["t"]) == 0:
        raise EvalInputError(f"{run / TRUTH_FILE}: no truth points")
    lat0, lon0 = float(truth_raw["lat"][0]), float(truth_raw["lon"][0])
    reports = _series(_read_features(run / REPORTS_FILE, "track_id", report_msg_type), lat0, lon0)
    det_path = run / DETECTIONS_FILE
    detections = _series(_read_features(det_path, None), lat0, lon0) if det_path.exists() else None
    data = RunData(_series(truth_raw, lat0, lon0), reports, detections, (lat0, lon0))
    intervals_path = run / INTERVALS_FILE
    if intervals_path.exists():
        data = restrict_truth(data, read_intervals(intervals_path))
        if not len(data.truth):
            raise EvalInputError(f"{run / TRUTH_FILE}: no truth points inside {intervals_path.name}")
    return data
