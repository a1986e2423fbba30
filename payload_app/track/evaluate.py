"""Score a SITL run: geolocation accuracy, h_acc honesty, coverage and multi-target tracking metrics.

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

**Truth at a time.** A vehicle is present at time ``t`` when it has a truth point within
``tol`` (a quarter of the median frame period) of ``t``, or ``t`` lies between two of its
consecutive points with no truth frame time in between (then it is interpolated linearly). A
vehicle missing from some frames therefore has a gap there: nothing is interpolated across it.
It is *visible* at ``t`` when its nearest point (both points, between two) says so. Ground
truth for tracking is the visible vehicles at each frame time.

**Which vehicle a report is about.** An observed report belongs to the nearest present vehicle
within ``gate_m``; farther, it is a false report. A coasting report belongs to the vehicle of
its track's last observed report (none: a false report) and its error is the distance to where
that vehicle really was, however far; when truth does not list that vehicle at that time (it
left the footprint plus margin) the report is *unscored*.

**Metrics, for observed and coasting reports separately** (``reports`` and ``coasting``):

* ``cep50_m`` / ``r95_m`` / ``rms_m``: median, 95th percentile and RMS horizontal error of the
  scored reports (``n`` of them);
* ``precision_5m``: scored reports within 5 m / (scored + false reports);
* ``h_acc_calibration``: fraction of scored reports with a finite ``h_acc_m`` whose error is at
  most ``2.45 x h_acc_m`` (2.45 = sqrt of the 95 % chi-square quantile with 2 degrees of freedom:
  about 0.95 for an honest 1-sigma circular h_acc, higher when h_acc is too cautious);
* ``recall_5m``: fraction of visible truth points (vehicle, frame time) with a report of the kind
  in ``(t - hold_s, t + tol]`` within 5 m of the vehicle at the report's time; ``recall`` gives it
  for observed, coasting and all reports;
* ``purity``: over the reports that have a vehicle (nearest within ``gate_m``), the share that
  belongs to the most frequent vehicle of their track;
* ``coasting_share``: coasting / (observed + coasting) track reports.

**Tracking metrics** (TrackEval's CLEAR, Identity, HOTA) use the observed reports. At each frame
time a track is present when it has a report in ``(t - hold_s, t + tol]`` (the picture the ground
station shows); its similarity to a visible vehicle is ``clip(1 - d / sim_zero_m, 0, 1)`` with
``d`` the distance between the report and that vehicle's truth at the report's own time. CLEAR
(MOTA) and Identity (IDF1) use similarity >= 0.5 (d <= 2.5 m by default); HOTA averages over
TrackEval's thresholds. :func:`score_perfect_identities` gives every matched report its vehicle's
id: the ceiling that the same positions reach with perfect association.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import sys
from collections import Counter, defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
from scipy.optimize import linear_sum_assignment

TRUTH_FILE = "truth.geojson"
REPORTS_FILE = "reports.geojson"
DETECTIONS_FILE = "detections.geojson"
INTERVALS_FILE = "detection_intervals.json"

REPORT_MSG_TYPE = "PAYLOAD_TRACK_REPORT"
SKIPPED_STATES = ("lost",)
COASTING_STATE = "coasting"
H_ACC_95_FACTOR = 2.45
"""sqrt(chi2.ppf(0.95, 2)) = 2.448: a 1-sigma circular h_acc times this holds 95 % of the errors."""
PRECISION_RADIUS_M = 5.0
"""Radius of precision@5 m and recall@5 m."""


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


def _frame_times(truth: PointSeries) -> np.ndarray:
    return np.unique(np.round(truth.t_unix_s, 6))


@dataclass(frozen=True)
class _VehicleTruth:
    vehicle_id: int
    t_unix_s: np.ndarray
    ne_m: np.ndarray
    visible: np.ndarray
    joined: np.ndarray
    """(len - 1,) True where consecutive points have no truth frame time between them."""


class TruthIndex:
    """Per-vehicle truth trajectories, present only where truth lists them (see the module doc)."""

    def __init__(self, truth: PointSeries) -> None:
        self.frame_times = _frame_times(truth)
        period = float(np.median(np.diff(self.frame_times))) if len(self.frame_times) > 1 else 1.0
        self.tol_s = 0.25 * period
        self._vehicles: list[_VehicleTruth] = []
        for vid in np.unique(truth.ids):
            sel = truth.ids == vid
            ts = truth.t_unix_s[sel]
            between = (np.searchsorted(self.frame_times, ts[1:] - self.tol_s, side="left")
                       - np.searchsorted(self.frame_times, ts[:-1] + self.tol_s, side="right"))
            self._vehicles.append(_VehicleTruth(int(vid), ts, truth.ne_m[sel], truth.visible[sel], between <= 0))
        self._cache: dict[tuple[float, bool], tuple[np.ndarray, np.ndarray]] = {}

    def at(self, t_unix_s: float, visible_only: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """``(vehicle_ids (V,), ne_m (V, 2))`` of the vehicles present (and visible) at a time."""
        key = (round(float(t_unix_s), 6), visible_only)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        ids, pos = [], []
        t = float(t_unix_s)
        for v in self._vehicles:
            found = self._one(v, t, visible_only)
            if found is not None:
                ids.append(v.vehicle_id)
                pos.append(found)
        out = np.array(ids, dtype=int), np.array(pos, dtype=float).reshape(-1, 2)
        if len(self._cache) < 200_000:
            self._cache[key] = out
        return out

    def _one(self, v: _VehicleTruth, t: float, visible_only: bool) -> np.ndarray | None:
        ts = v.t_unix_s
        i = int(np.searchsorted(ts, t))
        lo, hi = max(i - 1, 0), min(i, len(ts) - 1)
        near = lo if abs(ts[lo] - t) <= abs(ts[hi] - t) else hi
        if abs(ts[near] - t) <= self.tol_s:
            if visible_only and not v.visible[near]:
                return None
            if 0 < i < len(ts) and v.joined[i - 1]:
                return self._interp(v, i, t)
            return np.asarray(v.ne_m[near], dtype=float)
        if 0 < i < len(ts) and v.joined[i - 1]:
            if visible_only and not (v.visible[i - 1] and v.visible[i]):
                return None
            return self._interp(v, i, t)
        return None

    @staticmethod
    def _interp(v: _VehicleTruth, i: int, t: float) -> np.ndarray:
        t0, t1 = v.t_unix_s[i - 1], v.t_unix_s[i]
        w = 0.0 if t1 <= t0 else (t - t0) / (t1 - t0)
        return np.asarray((1.0 - w) * v.ne_m[i - 1] + w * v.ne_m[i], dtype=float)

    def segments(self) -> list[tuple[int, np.ndarray, bool]]:
        """``(vehicle_id, ne_m (K, 2), visible)`` runs of joined points with one visibility (for maps)."""
        out: list[tuple[int, np.ndarray, bool]] = []
        for v in self._vehicles:
            start = 0
            for k in range(1, len(v.t_unix_s) + 1):
                if k == len(v.t_unix_s) or not v.joined[k - 1] or v.visible[k] != v.visible[start]:
                    end = k + 1 if k < len(v.t_unix_s) and v.joined[k - 1] else k  # bridge a visibility change
                    out.append((v.vehicle_id, v.ne_m[start:end], bool(v.visible[start])))
                    start = k
        return out


def nearest_errors(points: PointSeries, truth: PointSeries | TruthIndex, gate_m: float,
                   visible_only: bool = False) -> tuple[np.ndarray, int]:
    """Horizontal error of each point to the nearest present vehicle at its time; ``(errors, n_beyond_gate)``."""
    index = truth if isinstance(truth, TruthIndex) else TruthIndex(truth)
    errors, beyond = [], 0
    for t, ne in zip(points.t_unix_s, points.ne_m, strict=True):
        _, pos = index.at(float(t), visible_only)
        d = np.hypot(*(pos - ne).T) if len(pos) else np.array([np.inf])
        if d.min() <= gate_m:
            errors.append(float(d.min()))
        else:
            beyond += 1
    return np.array(errors), beyond


@dataclass(frozen=True)
class ReportMatch:
    """Per report (aligned with ``RunData.reports``): ``vehicle`` (-1: false report), ``error_m``
    (NaN: unscored or false), ``nearest`` (nearest vehicle within the gate, -1 if none)."""

    vehicle: np.ndarray
    error_m: np.ndarray
    nearest: np.ndarray

    @property
    def scored(self) -> np.ndarray:
        return np.isfinite(self.error_m)

    @property
    def false(self) -> np.ndarray:
        return self.vehicle < 0


def match_reports(reports: PointSeries, index: TruthIndex, gate_m: float) -> ReportMatch:
    """Assign each report its vehicle and error (rules in the module doc)."""
    n = len(reports)
    vehicle = np.full(n, -1, dtype=int)
    nearest = np.full(n, -1, dtype=int)
    error = np.full(n, np.nan)
    followed: dict[int, int] = {}  # track id -> vehicle of its last observed report
    for k in range(n):  # time-ordered
        ids, pos = index.at(float(reports.t_unix_s[k]), visible_only=False)
        d = np.hypot(*(pos - reports.ne_m[k]).T) if len(ids) else np.zeros(0)
        if len(ids) and d.min() <= gate_m:
            nearest[k] = int(ids[int(np.argmin(d))])
        tid = int(reports.ids[k])
        if not reports.coasting[k]:
            vehicle[k] = nearest[k]
            if nearest[k] >= 0:
                error[k] = float(d.min())
                followed[tid] = int(nearest[k])
            else:
                followed.pop(tid, None)
            continue
        vid = followed.get(tid, -1)
        vehicle[k] = vid
        where = np.flatnonzero(ids == vid) if vid >= 0 else np.zeros(0, dtype=int)
        if len(where):
            error[k] = float(d[where[0]])
    return ReportMatch(vehicle, error, nearest)


def accuracy(errors: np.ndarray) -> dict[str, float | int]:
    if len(errors) == 0:
        return {"n": 0, "cep50_m": float("nan"), "r95_m": float("nan"), "rms_m": float("nan")}
    return {
        "n": len(errors),
        "cep50_m": float(np.median(errors)),
        "r95_m": float(np.percentile(errors, 95)),
        "rms_m": float(np.sqrt(np.mean(errors**2))),
    }


def purity(track_ids: np.ndarray, vehicles: np.ndarray) -> float:
    """Share of reports with a vehicle (>= 0) that belong to their track's most frequent vehicle."""
    by_track: dict[int, Counter[int]] = defaultdict(Counter)
    for tid, vid in zip(track_ids.tolist(), vehicles.tolist(), strict=True):
        if vid >= 0:
            by_track[tid][vid] += 1
    total = sum(sum(c.values()) for c in by_track.values())
    return float(sum(max(c.values()) for c in by_track.values()) / total) if total else float("nan")


def recall(reports: PointSeries, index: TruthIndex, hold_s: float, radius_m: float = PRECISION_RADIUS_M) -> float:
    """Fraction of visible truth points covered by a report within ``radius_m`` (see the module doc)."""
    covered = total = 0
    t_rep = reports.t_unix_s
    for t in index.frame_times:
        vids, _ = index.at(float(t), visible_only=True)
        if not len(vids):
            continue
        total += len(vids)
        window = np.flatnonzero((t_rep > t - hold_s) & (t_rep <= t + index.tol_s))
        hit: set[int] = set()
        for k in window:
            ids_k, pos_k = index.at(float(t_rep[k]), visible_only=False)
            if len(ids_k):
                d = np.hypot(*(pos_k - reports.ne_m[k]).T)
                hit.update(int(v) for v in ids_k[d <= radius_m])
        covered += len(hit.intersection(vids.tolist()))
    return covered / total if total else float("nan")


TRACK_STATE_CODES = {"tentative": 0, "confirmed": 1, "coasting": 2, "lost": 3}
"""Tracker states as small integers (:class:`TrackStates`)."""


@dataclass(frozen=True)
class TrackStates:
    """The tracker's own output at each frame (every state, reported or not): ``series`` one point
    per track per frame (``ids`` = track id), ``state`` (N,) :data:`TRACK_STATE_CODES`, aligned."""

    series: PointSeries
    state: np.ndarray


RECALL_CAUSES = ("covered", "no_detection", "unconfirmed", "not_tracked", "not_reported", "report_off")
"""Why a visible truth point is (not) covered by an observed report, in the order they are tested:

* ``covered``: an observed report in the window within 5 m (what :func:`recall` counts);
* ``report_off``: an observed report in the window whose nearest vehicle is this one, but > 5 m off;
* ``no_detection``: no geolocated detection of that frame within 5 m (detector or geolocation);
* ``unconfirmed``: a detection, and only a tentative track within 5 m (confirmation latency);
* ``not_tracked``: a detection, but no track within 5 m (association, or a filtered position off);
* ``not_reported``: a confirmed or coasting track within 5 m, but no report of it in the window
  (report scheduling, budget, coasting rules).

Without the tracker's states (a ``sitl run``'s files) the last three are one: ``not_reported``."""


@dataclass(frozen=True)
class RecallBreakdown:
    """Per visible truth point (vehicle, frame time): ``vehicle`` (P,), ``t_unix_s`` (P,), ``cause`` (P,)
    one of :data:`RECALL_CAUSES`."""

    vehicle: np.ndarray
    t_unix_s: np.ndarray
    cause: np.ndarray

    def counts(self) -> dict[str, int]:
        """Points per cause (every cause listed) and ``total``."""
        out = {c: int((self.cause == c).sum()) for c in RECALL_CAUSES}
        out["total"] = len(self.cause)
        return out

    def truth_index_of(self, truth: PointSeries) -> np.ndarray:
        """(P,) row of each point in ``truth`` (the nearest-time point of that vehicle)."""
        rows = np.empty(len(self.cause), dtype=int)
        for k, (vid, t) in enumerate(zip(self.vehicle.tolist(), self.t_unix_s.tolist(), strict=True)):
            cand = np.flatnonzero(truth.ids == vid)
            rows[k] = cand[int(np.argmin(np.abs(truth.t_unix_s[cand] - t)))]
        return rows


def _near_at(points: PointSeries, t: float, tol_s: float, centre: np.ndarray, radius_m: float,
             mask: np.ndarray | None = None) -> bool:
    lo, hi = np.searchsorted(points.t_unix_s, [t - tol_s, t + tol_s], side="left")
    hi = int(np.searchsorted(points.t_unix_s, t + tol_s, side="right"))
    sel = np.arange(int(lo), hi)
    if mask is not None:
        sel = sel[mask[sel]]
    return bool(len(sel)) and bool((np.hypot(*(points.ne_m[sel] - centre).T) <= radius_m).any())


def recall_breakdown(run: RunData, index: TruthIndex, hold_s: float, tracks: TrackStates | None = None,
                     radius_m: float = PRECISION_RADIUS_M, gate_m: float = 10.0) -> RecallBreakdown:
    """Classify every visible truth point by :data:`RECALL_CAUSES` (observed reports, the window of
    :func:`recall`). Detections come from ``run.detections`` (none: every uncovered point without a
    near report counts as ``no_detection``); ``tracks`` splits the tracking causes."""
    rep = run.observed
    near_vid = match_reports(rep, index, gate_m).nearest
    dets = run.detections
    tol = index.tol_s
    vehicles, times, causes = [], [], []
    for t in index.frame_times:
        vids, pos = index.at(float(t), visible_only=True)
        if not len(vids):
            continue
        window = np.flatnonzero((rep.t_unix_s > t - hold_s) & (rep.t_unix_s <= t + tol))
        hit: set[int] = set()
        near: set[int] = set()
        for k in window:
            ids_k, pos_k = index.at(float(rep.t_unix_s[k]), visible_only=False)
            if len(ids_k):
                hit.update(int(v) for v in ids_k[np.hypot(*(pos_k - rep.ne_m[k]).T) <= radius_m])
            near.add(int(near_vid[k]))
        for vid, p in zip(vids.tolist(), pos, strict=True):
            if vid in hit:
                cause = "covered"
            elif vid in near:
                cause = "report_off"
            elif dets is None or not _near_at(dets, float(t), tol, p, radius_m):
                cause = "no_detection"
            elif tracks is None:
                cause = "not_reported"
            else:
                s, code = tracks.series, tracks.state
                if _near_at(s, float(t), tol, p, radius_m, (code == 1) | (code == 2)):
                    cause = "not_reported"
                elif _near_at(s, float(t), tol, p, radius_m, code == 0):
                    cause = "unconfirmed"
                else:
                    cause = "not_tracked"
            vehicles.append(vid)
            times.append(float(t))
            causes.append(cause)
    return RecallBreakdown(np.array(vehicles, dtype=int), np.array(times, dtype=float), np.array(causes, dtype=str))


def report_metrics(reports: PointSeries, match: ReportMatch, index: TruthIndex, hold_s: float,
                   gate_m: float) -> dict[str, float | int]:
    """Accuracy, precision@5 m, h_acc calibration, recall and purity of one kind of report."""
    scored = match.scored
    err = match.error_m[scored]
    h_acc = reports.h_acc_m[scored]
    has_h = np.isfinite(h_acc) & (h_acc > 0)
    judged = int(scored.sum() + match.false.sum())
    return {
        **accuracy(err),
        "reports_total": len(reports),
        "false": int(match.false.sum()),
        "unscored": int((~scored & ~match.false).sum()),
        "beyond_gate": int((match.nearest < 0).sum()),
        "precision_5m": float((err <= PRECISION_RADIUS_M).sum() / judged) if judged else float("nan"),
        "h_acc_calibration": float((err[has_h] <= H_ACC_95_FACTOR * h_acc[has_h]).mean()) if has_h.any()
        else float("nan"),
        "h_acc_n": int(has_h.sum()),
        "h_acc_median_m": float(np.median(h_acc[has_h])) if has_h.any() else float("nan"),
        "recall_5m": recall(reports, index, hold_s),
        "purity": purity(reports.ids, match.nearest),
    }


def trackeval_data(
    run: RunData, hold_s: float = 1.0, sim_zero_m: float = 5.0, perfect_ids: bool = False,
    index: TruthIndex | None = None,
) -> dict[str, Any]:
    """TrackEval's per-sequence dict (ids remapped to 0..n-1) of the observed reports, built as in
    the module docstring."""
    index = TruthIndex(run.truth) if index is None else index
    times = index.frame_times
    tol = index.tol_s
    rep = run.observed
    distances: dict[int, dict[int, float]] = {}  # report index -> vehicle id -> metres, at report time

    def report_distances(k: int) -> dict[int, float]:
        if k not in distances:
            ids_at, pos_at = index.at(float(rep.t_unix_s[k]), visible_only=False)
            d = np.hypot(*(pos_at - rep.ne_m[k]).T) if len(ids_at) else np.zeros(0)
            distances[k] = dict(zip(ids_at.tolist(), np.atleast_1d(d).tolist(), strict=True))
        return distances[k]

    gt_ids_t, tr_ids_t, sims_t = [], [], []
    fake_id = int(rep.ids.max()) + 1_000_000 if len(rep) else 1_000_000
    for t in times:
        vids, _ = index.at(float(t), visible_only=True)
        window = np.flatnonzero((rep.t_unix_s > t - hold_s) & (rep.t_unix_s <= t + tol))
        latest: dict[int, int] = {}
        for k in window:  # time-ordered: the last one per track wins
            latest[int(rep.ids[k])] = int(k)
        tids = np.array(sorted(latest), dtype=int)
        sim = np.zeros((len(vids), len(tids)))
        vid_list = vids.tolist()
        for j, tid in enumerate(tids):
            d_by_vid = report_distances(latest[int(tid)])
            d = np.array([d_by_vid.get(v, np.inf) for v in vid_list], dtype=float)
            sim[:, j] = np.clip(1.0 - d / sim_zero_m, 0.0, 1.0)
        if perfect_ids and sim.size:
            rows, cols = linear_sum_assignment(-sim)
            relabelled = np.array([fake_id + int(t_id) for t_id in tids], dtype=int)
            for r, c in zip(rows, cols, strict=True):
                if sim[r, c] > 0:
                    relabelled[c] = int(vids[r])
            tids = relabelled
        gt_ids_t.append(vids)
        tr_ids_t.append(tids)
        sims_t.append(sim)
    gt_map = {v: i for i, v in enumerate(sorted({int(x) for ids in gt_ids_t for x in ids}))}
    tr_map = {v: i for i, v in enumerate(sorted({int(x) for ids in tr_ids_t for x in ids}))}
    return {
        "num_timesteps": len(times),
        "num_gt_ids": len(gt_map),
        "num_tracker_ids": len(tr_map),
        "num_gt_dets": int(sum(len(x) for x in gt_ids_t)),
        "num_tracker_dets": int(sum(len(x) for x in tr_ids_t)),
        "gt_ids": [np.array([gt_map[int(x)] for x in ids], dtype=int) for ids in gt_ids_t],
        "tracker_ids": [np.array([tr_map[int(x)] for x in ids], dtype=int) for ids in tr_ids_t],
        "similarity_scores": sims_t,
    }


def _trackeval_metrics() -> Any:
    """``trackeval.metrics``, imported on first use (it is slow to import). TrackEval's package
    import prints notices of optional dataset modules (e.g. BURST without pycocotools) on
    stdout; they go to stderr so a command's stdout stays machine-readable."""
    with contextlib.redirect_stdout(sys.stderr):
        import trackeval.metrics
    return trackeval.metrics


def mot_metrics(data: dict[str, Any]) -> dict[str, float]:
    """MOTA, IDF1, HOTA (+ components) of one sequence via TrackEval."""
    metrics = _trackeval_metrics()
    CLEAR, HOTA, Identity = metrics.CLEAR, metrics.HOTA, metrics.Identity
    clear = CLEAR({"THRESHOLD": 0.5, "PRINT_CONFIG": False}).eval_sequence(data)
    ident = Identity({"THRESHOLD": 0.5, "PRINT_CONFIG": False}).eval_sequence(data)
    hota = HOTA().eval_sequence(data)
    return {
        "MOTA": float(clear["MOTA"]),
        "MOTP": float(clear["MOTP"]),
        "IDSW": float(clear["IDSW"]),
        "CLR_FP": float(clear["CLR_FP"]),
        "CLR_FN": float(clear["CLR_FN"]),
        "IDF1": float(ident["IDF1"]),
        "HOTA": float(np.mean(hota["HOTA"])),
        "DetA": float(np.mean(hota["DetA"])),
        "AssA": float(np.mean(hota["AssA"])),
    }


def score_run(run: RunData, hold_s: float = 1.0, sim_zero_m: float = 5.0, gate_m: float = 10.0,
              mot: bool = True) -> dict[str, Any]:
    """Every metric of a run (module doc): observed and coasting reports, coverage, MOT and its ceiling
    (``mot=False`` leaves the TrackEval metrics out, for fast parameter sweeps), and the recall
    breakdown (:func:`recall_breakdown`)."""
    index = TruthIndex(run.truth)
    match = match_reports(run.reports, index, gate_m)
    obs, coast = ~run.reports.coasting, run.reports.coasting

    def sub(mask: np.ndarray) -> ReportMatch:
        return ReportMatch(match.vehicle[mask], match.error_m[mask], match.nearest[mask])

    n_obs, n_coast = int(obs.sum()), int(coast.sum())
    out: dict[str, Any] = {
        "reports": report_metrics(run.observed, sub(obs), index, hold_s, gate_m),
        "coasting": report_metrics(run.coasting, sub(coast), index, hold_s, gate_m),
        "all_reports": {"recall_5m": recall(run.reports, index, hold_s),
                        "purity": purity(run.reports.ids, match.nearest)},
        "coasting_share": n_coast / (n_obs + n_coast) if n_obs + n_coast else float("nan"),
        "params": {"hold_s": hold_s, "sim_zero_m": sim_zero_m, "gate_m": gate_m,
                   "precision_radius_m": PRECISION_RADIUS_M, "h_acc_95_factor": H_ACC_95_FACTOR},
        "scored_intervals_unix_s": None if run.intervals_unix_s is None
        else [[on, None if math.isinf(off) else off] for on, off in run.intervals_unix_s],
        "counts": {"truth_points": len(run.truth), "visible_truth_points": int(run.truth.visible.sum()),
                   "reports": len(run.reports), "observed_reports": n_obs, "coasting_reports": n_coast,
                   "vehicles": len(np.unique(run.truth.ids)), "tracks": len(np.unique(run.reports.ids))},
    }
    if mot:
        out["tracking"] = mot_metrics(trackeval_data(run, hold_s, sim_zero_m, index=index))
        out["tracking_perfect_ids"] = mot_metrics(trackeval_data(run, hold_s, sim_zero_m, perfect_ids=True,
                                                                 index=index))
    if run.detections is not None:
        det_err, det_far = nearest_errors(run.detections, index, gate_m)
        out["detections"] = {**accuracy(det_err), "beyond_gate": det_far}
    out["recall_breakdown"] = recall_breakdown(run, index, hold_s, gate_m=gate_m).counts()
    return out


def score_perfect_identities(run: RunData, hold_s: float = 1.0, sim_zero_m: float = 5.0) -> dict[str, float]:
    """MOT metrics of the same reports with every matched report relabelled to its vehicle's id."""
    return mot_metrics(trackeval_data(run, hold_s, sim_zero_m, perfect_ids=True))


def format_table(metrics: dict[str, Any]) -> str:
    """A plain-text summary table: one column for observed, one for coasting reports."""
    from tabulate import tabulate

    def num(v: Any, fmt: str = ".2f") -> str:
        return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, fmt)

    obs, coast = metrics["reports"], metrics["coasting"]
    rows: list[Sequence[Any]] = [
        ["reports (scored / total)", f"{obs['n']} / {obs['reports_total']}",
         f"{coast['n']} / {coast['reports_total']}"],
        ["CEP50 / R95 (m)", f"{num(obs['cep50_m'])} / {num(obs['r95_m'])}",
         f"{num(coast['cep50_m'])} / {num(coast['r95_m'])}"],
        ["precision@5 m", num(obs["precision_5m"], ".3f"), num(coast["precision_5m"], ".3f")],
        ["h_acc calibration (err <= 2.45 h_acc)", num(obs["h_acc_calibration"], ".3f"),
         num(coast["h_acc_calibration"], ".3f")],
        ["median h_acc (m)", num(obs["h_acc_median_m"]), num(coast["h_acc_median_m"])],
        ["recall of visible truth @5 m", num(obs["recall_5m"], ".3f"), num(coast["recall_5m"], ".3f")],
        ["purity", num(obs["purity"], ".3f"), num(coast["purity"], ".3f")],
        ["false / unscored", f"{obs['false']} / {obs['unscored']}", f"{coast['false']} / {coast['unscored']}"],
    ]
    table = str(tabulate(rows, headers=["reports", "observed", "coasting"]))
    other: list[Sequence[Any]] = []
    if "detections" in metrics:
        d = metrics["detections"]
        other.append(["detections CEP50 / R95 (m)", f"{num(d['cep50_m'])} / {num(d['r95_m'])}", f"n={d['n']}"])
    other.append(["coasting share of track reports", num(metrics["coasting_share"], ".3f"), ""])
    other.append(["recall, all reports", num(metrics["all_reports"]["recall_5m"], ".3f"), ""])
    if "recall_breakdown" in metrics:
        bd = metrics["recall_breakdown"]
        other.append(["visible truth points: " + ", ".join(c for c in RECALL_CAUSES),
                      " / ".join(str(bd[c]) for c in RECALL_CAUSES), f"of {bd['total']}"])
    if "tracking" in metrics:
        trk, ceil = metrics["tracking"], metrics["tracking_perfect_ids"]
        for key in ("MOTA", "IDF1", "HOTA", "IDSW"):
            other.append([key, f"{trk[key]:.3f}", f"ceiling {ceil[key]:.3f}"])
    return table + "\n\n" + str(tabulate(other, headers=["metric", "value", "note"]))


def plot_run(run: RunData, path: str | Path, gate_m: float = 10.0, index: TruthIndex | None = None,
             match: ReportMatch | None = None) -> None:
    """PNG: truth vs reports on the ground (left: visible truth solid, out of view dotted, no line
    across a gap; observed reports dots, coasting crosses), error histograms (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    index = TruthIndex(run.truth) if index is None else index
    match = match_reports(run.reports, index, gate_m) if match is None else match
    fig, (ax_map, ax_hist) = plt.subplots(1, 2, figsize=(13, 6))
    for _, ne, visible in index.segments():
        if visible:
            ax_map.plot(ne[:, 1], ne[:, 0], "-", color="0.6", lw=3, alpha=0.6)
        else:
            ax_map.plot(ne[:, 1], ne[:, 0], ":", color="0.75", lw=1.2)
    cmap = plt.get_cmap("tab20")
    rep = run.reports
    for k, tid in enumerate(np.unique(rep.ids)):
        sel = rep.ids == tid
        o, c = sel & ~rep.coasting, sel & rep.coasting
        ax_map.plot(rep.ne_m[o, 1], rep.ne_m[o, 0], ".", ms=3, color=cmap(k % 20))
        ax_map.plot(rep.ne_m[c, 1], rep.ne_m[c, 0], "x", ms=3, mew=0.6, color=cmap(k % 20), alpha=0.6)
    ax_map.set(xlabel="east (m)", ylabel="north (m)", aspect="equal",
               title="truth (grey; dotted: out of view) vs reports (dots; x: coasting)")
    bins = np.linspace(0.0, max(gate_m, 20.0), 41)
    if run.detections is not None:
        err, _ = nearest_errors(run.detections, index, gate_m)
        if len(err):
            ax_hist.hist(err, bins=bins, alpha=0.5, label=f"detections: CEP50 {np.median(err):.2f} m")
    for name, mask in (("observed reports", ~rep.coasting), ("coasting reports", rep.coasting)):
        err = match.error_m[mask]
        err = err[np.isfinite(err)]
        if len(err):
            ax_hist.hist(np.minimum(err, bins[-1]), bins=bins, alpha=0.5,
                         label=f"{name}: CEP50 {np.median(err):.2f} m (last bin: beyond)")
    ax_hist.set(xlabel="horizontal error (m)", ylabel="count", title="geolocation error")
    if ax_hist.get_legend_handles_labels()[1]:
        ax_hist.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def evaluate_run_dir(run_dir: str | Path, hold_s: float = 1.0, sim_zero_m: float = 5.0,
                     gate_m: float = 10.0) -> dict[str, Any]:
    """Score a run directory, write ``metrics_track.json`` and ``track_eval.png`` into it."""
    run = load_run(run_dir)
    metrics = score_run(run, hold_s, sim_zero_m, gate_m)
    out = Path(run_dir)
    (out / "metrics_track.json").write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    plot_run(run, out / "track_eval.png", gate_m)
    return metrics
