"""Camera mount misalignment and exposure latency from a flight record (``payload-app calibrate boresight``).

Idea: a vehicle on the ground is where it is, whichever way the aircraft was heading and however
fast it flew when it was seen. A boresight error moves every geolocation by an offset fixed to
the camera, so it turns with the heading; an exposure latency moves it along the velocity by
``speed x latency``. Repeated sightings of the same vehicles from different headings and speeds
therefore scatter less when located with the right ``[roll, pitch, yaw]`` and latency.

Data (flight record schema 2, :mod:`payload_app.report.record_schema`): every ``tracks`` row
with ``updated = 1`` is one sighting: the box of the detection associated in that frame and the
frame set's recorded pose (same ``t_boot_ms``). A fixed mount is assumed (gimbal attitudes are
not recorded).

Objects: a track whose sightings move less than ``stationary_speed_m_s`` is stationary; the
stationary tracks within ``merge_radius_m`` of each other are one parked vehicle (seen again on
a later pass under a new track id). Each stationary object contributes its sightings' offsets
from their mean, weighted by ``stationary_weight``; each moving track, cut into pieces of at
most ``moving_window_s``, contributes the offsets from a constant-velocity fit. The parameters
minimise the robust (``soft_l1``, scale ``f_scale_m``) sum of squares with
:func:`scipy.optimize.least_squares`, with a weak prior about the profile's values
(``prior_sigma``); their covariance is ``s^2 (J^T J)^-1`` from its Jacobian
at the solution, ``s^2`` the residual variance per degree of freedom.

Output (JSON, :meth:`BoresightEstimate.to_json`): ``boresight_roll_deg``, ``boresight_pitch_deg``,
``boresight_yaw_deg`` (the values for the ``[geo]`` keys of the same names, i.e. absolute, not
increments) and ``exposure_latency_ms``, their 1-sigma in ``sigma``, the covariance, counts and
the scatter before and after. ``geo.boresight_file`` applies such a file.
"""

from __future__ import annotations

import json
import math
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from payload_app.geo.settings import GeoSettings
from payload_app.types import Detection, VehicleState

PARAM_NAMES = ("boresight_roll_deg", "boresight_pitch_deg", "boresight_yaw_deg", "exposure_latency_ms")
_PARAM_UNIT = np.array([1.0, 1.0, 1.0, 100.0])
"""Internal parameter units (deg, deg, deg, 100 ms): similar sensitivities for the optimiser."""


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
class CalibrationSettings:
    """How sightings become objects and how they are weighted (see the module doc)."""

    stationary_speed_m_s: float = 0.7
    merge_radius_m: float = 3.0
    stationary_weight: float = 4.0
    moving_window_s: float = 4.0
    min_sightings: int = 3
    f_scale_m: float = 1.0
    prior_sigma: tuple[float, float, float, float] = (2.0, 2.0, 2.0, 50.0)
    """A weak prior about the profile's values (deg, deg, deg, ms), weighed against the data's own
    residual noise:
    keeps directions the flight cannot tell apart (pitch and latency at one constant speed) near
    the start instead of wandering; the Jacobian uncertainty then shows them as large."""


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
        frames = db.execute(
            "SELECT t_boot_ms, lat_deg, lon_deg, alt_amsl_m, alt_rel_home_m, q_w, q_x, q_y, q_z, vel_n_m_s, vel_e_m_s, "
            "vel_d_m_s FROM frame_sets WHERE t_boot_ms IS NOT NULL AND lat_deg IS NOT NULL AND q_w IS NOT NULL "
            "AND (stale IS NULL OR stale = 0) ORDER BY t_boot_ms").fetchall()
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
        values = [f[k] for k in range(len(f))]
        if not all(v is not None and math.isfinite(v) for v in values):
            continue
        index[round(float(f["t_boot_ms"]), 3)] = len(states)
        states.append(VehicleState(
            t_boot_ms=float(f["t_boot_ms"]), lat_deg=f["lat_deg"], lon_deg=f["lon_deg"], alt_amsl_m=f["alt_amsl_m"],
            alt_rel_home_m=f["alt_rel_home_m"], vel_ned_m_s=(f["vel_n_m_s"], f["vel_e_m_s"], f["vel_d_m_s"]),
            q_ned_frd=(f["q_w"], f["q_x"], f["q_y"], f["q_z"])))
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


def _with_params(settings: GeoSettings, params: np.ndarray) -> GeoSettings:
    """Settings with the four values (deg, deg, deg, ms) and no boresight file."""
    update: dict[str, Any] = {name: float(v) for name, v in zip(PARAM_NAMES, params, strict=True)}
    update["boresight_file"] = None
    return settings.model_copy(update=update)


class _Poses:
    """Each frame's camera pose located once with zero boresight and latency; :meth:`at` turns it
    into the pose for other values (pointing from the camera model, position moved along the
    recorded velocity) without locating the vehicle again."""

    def __init__(self, sightings: Sightings, settings: GeoSettings, origin: Any) -> None:
        from payload_app.geo.geolocate import Geolocator, GeoRejected

        self.settings = settings
        self.geo = Geolocator(_with_params(settings, np.zeros(4)), origin=origin)
        self.base: dict[int, Any] = {}
        for k in np.unique(sightings.frame).tolist():
            try:
                self.base[k] = self.geo.pose(sightings.states[k])
            except GeoRejected:
                continue
        self.states = sightings.states

    def at(self, params: np.ndarray) -> dict[int, Any]:
        import dataclasses

        from payload_app.geo.build import build_camera

        # Fixed mount: r_ned_optical = r_ned_frd r_frd_optical, so another boresight is one constant
        # rotation on the right: r_frd_optical(0)^T r_frd_optical(params).
        level = (1.0, 0.0, 0.0, 0.0)
        turn = self.geo.camera.r_ned_optical(level).T @ build_camera(
            _with_params(self.settings, params)).r_ned_optical(level)
        latency_s = float(params[3]) / 1000.0
        return {k: dataclasses.replace(pose, r_ned_optical=pose.r_ned_optical @ turn,
                                       cam_pos_ned_m=pose.cam_pos_ned_m + pose.vel_ned_m_s * latency_s)
                for k, pose in self.base.items()}


def locate(sightings: Sightings, settings: GeoSettings, params: np.ndarray, origin: Any = None,
           poses: _Poses | None = None) -> np.ndarray:
    """(N, 2) north/east metres of every sighting located with ``params`` (NaN where rejected)."""
    poses = _Poses(sightings, settings, origin) if poses is None else poses
    by_frame = poses.at(params)
    out = np.full((len(sightings), 2), np.nan)
    order = np.argsort(sightings.frame, kind="stable")
    frames = sightings.frame[order]
    starts = np.flatnonzero(np.r_[True, frames[1:] != frames[:-1]])
    for a, b in zip(starts, np.r_[starts[1:], len(frames)], strict=True):
        pose = by_frame.get(int(frames[a]))
        if pose is None:
            continue
        idx = order[a:b]
        out[idx] = poses.geo.ground_points(sightings.uv_px[idx], pose, sightings.point_height_m)[:, :2]
    return out


@dataclass(frozen=True)
class _Object:
    rows: np.ndarray
    stationary: bool


def _objects(sightings: Sightings, ne_m: np.ndarray, cal: CalibrationSettings, merge: bool = True) -> list[_Object]:
    """Stationary vehicles (tracks merged by position unless ``merge`` is False) and pieces of moving tracks."""
    stationary: list[tuple[np.ndarray, np.ndarray]] = []  # (rows, mean position)
    moving: list[_Object] = []
    for tid in np.unique(sightings.track_id):
        rows = np.flatnonzero((sightings.track_id == tid) & np.isfinite(ne_m).all(axis=1))
        if len(rows) < cal.min_sightings:
            continue
        t = sightings.t_s[rows]
        span = float(t.max() - t.min())
        design = np.column_stack([np.ones(len(t)), t - t.mean()])
        coef, *_ = np.linalg.lstsq(design, ne_m[rows], rcond=None)
        if span > 0 and float(np.hypot(*coef[1])) < cal.stationary_speed_m_s:
            stationary.append((rows, ne_m[rows].mean(axis=0)))
            continue
        start = float(t.min())
        while start <= t.max():
            piece = rows[(t >= start) & (t < start + cal.moving_window_s)]
            if len(piece) >= cal.min_sightings:
                moving.append(_Object(piece, False))
            start += cal.moving_window_s
    # Merge stationary tracks into parked vehicles seen on several passes: closest pairs first,
    # never two tracks of the same group that were alive at the same time (two vehicles).
    group = list(range(len(stationary)))
    spans = [(float(sightings.t_s[r].min()), float(sightings.t_s[r].max())) for r, _ in stationary]
    members: dict[int, list[int]] = {i: [i] for i in range(len(stationary))}
    pairs = sorted((float(np.hypot(*(stationary[i][1] - stationary[j][1]))), i, j)
                   for i in range(len(stationary)) for j in range(i + 1, len(stationary))) if merge else []
    for d, i, j in pairs:
        if d > cal.merge_radius_m:
            break
        gi, gj = group[i], group[j]
        if gi == gj or any(spans[a][0] <= spans[b][1] and spans[b][0] <= spans[a][1]
                           for a in members[gi] for b in members[gj]):
            continue
        for k in members.pop(gj):
            group[k] = gi
            members[gi].append(k)
    return [_Object(np.concatenate([stationary[k][0] for k in ks]), True) for ks in members.values()] + moving


def _residuals(sightings: Sightings, ne_m: np.ndarray, objects: list[_Object], cal: CalibrationSettings,
               n_rows: int) -> np.ndarray:
    """Weighted offsets (metres), 2 per sighting of every object; rejected sightings give 0."""
    out: list[np.ndarray] = []
    for obj in objects:
        p = ne_m[obj.rows]
        ok = np.isfinite(p).all(axis=1)
        r = np.zeros_like(p)
        if ok.sum() >= 2:
            q = p[ok]
            if obj.stationary:
                r[ok] = (q - q.mean(axis=0)) * math.sqrt(cal.stationary_weight)
            else:
                t = sightings.t_s[obj.rows][ok]
                design = np.column_stack([np.ones(len(t)), t - t.mean()])
                coef, *_ = np.linalg.lstsq(design, q, rcond=None)
                r[ok] = q - design @ coef
        out.append(r.reshape(-1))
    res = np.concatenate(out) if out else np.zeros(0)
    assert len(res) == 2 * n_rows
    return res


@dataclass(frozen=True)
class BoresightEstimate:
    """Estimated ``[roll, pitch, yaw]`` (deg) and latency (ms), 1-sigma and covariance (same order)."""

    values: np.ndarray
    sigma: np.ndarray
    covariance: np.ndarray
    n_sightings: int
    n_objects: int
    n_stationary: int
    scatter_rms_before_m: float
    scatter_rms_after_m: float
    start: np.ndarray
    converged: bool
    message: str
    record: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return round(float(v), 6) if math.isfinite(v) else None

        return {
            **{name: num(v) for name, v in zip(PARAM_NAMES, self.values, strict=True)},
            "sigma": {name: num(v) for name, v in zip(PARAM_NAMES, self.sigma, strict=True)},
            "covariance": [[num(c) for c in row] for row in self.covariance],
            "start": {name: num(v) for name, v in zip(PARAM_NAMES, self.start, strict=True)},
            "n_sightings": self.n_sightings,
            "n_objects": self.n_objects,
            "n_stationary_objects": self.n_stationary,
            "scatter_rms_m": {"before": num(self.scatter_rms_before_m), "after": num(self.scatter_rms_after_m)},
            "converged": self.converged,
            "message": self.message,
            "record": self.record,
            "units": "degrees; exposure_latency_ms in milliseconds (exposure after the frame time stamp)",
            **self.extra,
        }


def calibrate_boresight(session_dir: Path, settings: GeoSettings,
                        cal: CalibrationSettings | None = None) -> BoresightEstimate:
    """Estimate the boresight and latency from a session directory (see the module doc)."""
    from payload_app.geo.frames import GeoOrigin

    cal = cal or CalibrationSettings()
    sightings = load_sightings(session_dir, settings)
    s0 = sightings.states[0]
    origin = GeoOrigin(s0.lat_deg, s0.lon_deg, s0.alt_amsl_m - s0.alt_rel_home_m,
                       geoid_height_m=settings.geoid_height_m)
    start = np.array([getattr(settings, name) for name in PARAM_NAMES], dtype=float)
    poses = _Poses(sightings, settings, origin)
    ne0 = locate(sightings, settings, start, poses=poses)
    if not _objects(sightings, ne0, cal, merge=False):
        raise BoresightError(f"{session_dir}: no vehicle was seen {cal.min_sightings} times or more; nothing to align")
    # Pass 1: every track on its own (no risk of merging two parked neighbours); pass 2: parked
    # vehicles merged across passes where pass 1 put them within merge_radius_m.
    first = _fit(sightings, poses, _objects(sightings, ne0, cal, merge=False), cal, start)
    ne1 = locate(sightings, settings, first.x * _PARAM_UNIT, poses=poses)
    objects = _objects(sightings, ne1, cal)
    # The prior's residuals in units of the data's own noise (robust sigma of pass 1's offsets),
    # so that it weighs as a prior of prior_sigma and no more.
    data = first.result.fun[:-4]
    scale_m = float(1.4826 * np.median(np.abs(data[data != 0]))) if np.any(data != 0) else 1.0
    estimate = _fit(sightings, poses, objects, cal, first.x * _PARAM_UNIT, before=start,
                    prior_scale_m=max(scale_m, 1e-3))
    return _estimate(estimate, objects, start, str(session_dir), len(sightings))


@dataclass(frozen=True)
class _Fit:
    x: np.ndarray
    result: Any
    r0: np.ndarray
    n_rows: int


def _fit(sightings: Sightings, poses: _Poses, objects: list[_Object], cal: CalibrationSettings,
         start: np.ndarray, before: np.ndarray | None = None, prior_scale_m: float = 1.0) -> _Fit:
    """Least squares from ``start``; the scatter ``r0`` is evaluated at ``before`` (default ``start``)."""
    from scipy.optimize import least_squares

    rows = np.concatenate([o.rows for o in objects])
    # Re-index so that each object's rows are contiguous in the residual vector.
    offsets = np.cumsum([0] + [len(o.rows) for o in objects])
    local = [_Object(np.arange(a, b), o.stationary) for o, a, b in zip(objects, offsets[:-1], offsets[1:], strict=True)]
    sub = Sightings(sightings.states, sightings.frame[rows], sightings.track_id[rows], sightings.uv_px[rows],
                    sightings.t_s[rows], sightings.point_height_m)

    prior_x = (start if before is None else before) / _PARAM_UNIT
    prior_sigma_x = np.asarray(cal.prior_sigma, dtype=float) / _PARAM_UNIT

    def fun(x: np.ndarray) -> np.ndarray:
        data = _residuals(sub, locate(sub, poses.settings, x * _PARAM_UNIT, poses=poses), local, cal, len(rows))
        return np.concatenate([data, prior_scale_m * (x - prior_x) / prior_sigma_x])

    x0 = start / _PARAM_UNIT
    r0 = fun(prior_x)[:-4]
    result = least_squares(fun, x0, loss="soft_l1", f_scale=cal.f_scale_m, diff_step=1e-2, x_scale=1.0,
                           max_nfev=200)
    return _Fit(result.x, result, r0, len(rows))


def _estimate(fit: _Fit, objects: list[_Object], start: np.ndarray, record: str, n_all: int) -> BoresightEstimate:
    result, r0 = fit.result, fit.r0
    n_stationary = sum(o.stationary for o in objects)
    dof = len(result.fun) - 4 - sum(2 if o.stationary else 4 for o in objects)  # the prior rows pay for x
    values = result.x * _PARAM_UNIT
    jac = np.asarray(result.jac)
    try:
        s2 = 2.0 * float(result.cost) / max(dof, 1)
        cov_x = np.linalg.inv(jac.T @ jac) * s2
        covariance = cov_x * np.outer(_PARAM_UNIT, _PARAM_UNIT)
    except np.linalg.LinAlgError:
        covariance = np.full((4, 4), np.inf)
    sigma = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    if not np.isfinite(sigma).all() or (sigma > 50.0 * _PARAM_UNIT).any():
        message = "not observable from this record (too few headings/speeds or vehicles): sigma is huge"
    else:
        message = str(result.message)

    def rms(r: np.ndarray) -> float:
        return float(np.sqrt(np.mean(r**2))) if len(r) else float("nan")

    return BoresightEstimate(values, sigma, covariance, fit.n_rows, len(objects), n_stationary, rms(r0),
                             rms(result.fun[:-4]), start, bool(result.success), message, record,
                             extra={"n_sightings_in_record": n_all})
