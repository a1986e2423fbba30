"""Camera mount misalignment and exposure latency from a flight record (``payload-app calibrate boresight``).

Idea: a vehicle on the ground is where it is, whichever way the aircraft was heading and however
fast it flew when it was seen. A boresight error moves every geolocation by an offset fixed to
the camera, so it turns with the heading; an exposure latency moves it along the velocity by
``speed x latency``. Repeated sightings of the same vehicles from different headings and speeds
therefore scatter less when located with the right ``[roll, pitch, yaw]`` and latency.

Data: the record's sightings (:mod:`payload_app.geo.boresight_data`: every associated box with
its frame set's recorded pose; a fixed mount is assumed).

Objects: a track whose sightings move less than ``stationary_speed_m_s`` is stationary; the
stationary tracks within ``merge_radius_m`` of each other are one parked vehicle (seen again on
a later pass under a new track id). Each stationary object contributes its sightings' offsets
from their mean, weighted by ``stationary_weight``; each moving track, cut into pieces of at
most ``moving_window_s``, contributes the offsets from a constant-velocity fit. The parameters
minimise the robust (``soft_l1``, scale ``f_scale_m``) sum of squares with
:func:`scipy.optimize.least_squares` plus a Gaussian prior about the profile's values (MAP; prior
sigmas: the profile's ``sigma_attitude_deg``, ``sigma_yaw_deg`` and ``sigma_timing_ms`` unless
:class:`CalibrationSettings` gives others), in units of the data's robust noise ``s``.

Honesty (see :class:`CalibrationSettings`):

* Observability: from the data-only Fisher information ``J^T W J / s^2`` the worst determined
  parameter is held at the profile's value while its data-only sigma exceeds ``max_sigma_ratio``
  of its prior sigma (a constant-speed lawnmower cannot tell latency from pitch); a held
  parameter keeps its prior sigma, propagated into the estimated ones (consider covariance).
* Uncertainty: the posterior ``(J^T W J / s^2 + P)^-1``, each sigma raised where a cluster-robust
  (by object) sandwich or the jackknife of the cross-validation refits is larger.
* Cross-validation: the objects in ``cv_folds`` time blocks; each left out, the free parameters
  refitted on the rest, its scatter compared with the profile's values. Not better: hold the
  worst determined parameter and try again; nothing left: :class:`BoresightRefused`.

Output (JSON, :meth:`BoresightEstimate.to_json`): ``boresight_roll_deg``, ``boresight_pitch_deg``,
``boresight_yaw_deg`` (the values for the ``[geo]`` keys of the same names, i.e. absolute, not
increments) and ``exposure_latency_ms``, their 1-sigma in ``sigma``, the covariance, counts and
the scatter before and after. ``geo.boresight_file`` applies such a file.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from payload_app.geo.boresight_data import PARAM_NAMES, BoresightError, Sightings, load_sightings
from payload_app.geo.settings import GeoSettings

_PARAM_UNIT = np.array([1.0, 1.0, 1.0, 100.0])
"""Internal parameter units (deg, deg, deg, 100 ms): similar sensitivities for the optimiser."""


@dataclass(frozen=True)
class CalibrationSettings:
    """How sightings become objects, how they are weighted, and when a parameter or a whole
    calibration is not trusted (see the module doc)."""

    stationary_speed_m_s: float = 0.7
    merge_radius_m: float = 3.0
    stationary_weight: float = 4.0
    moving_window_s: float = 4.0
    min_sightings: int = 3
    f_scale_m: float = 1.0
    prior_sigma_deg: tuple[float, float, float] | None = None
    """Prior 1-sigma of the boresight roll, pitch and yaw about the profile's values (deg); None:
    the profile's own uncalibrated pointing error (``sigma_attitude_deg``, twice, and
    ``sigma_yaw_deg``), which is what geolocation assumes without a calibration."""
    latency_prior_sigma_ms: float | None = None
    """Prior 1-sigma of the exposure latency about the profile's value (ms); None: the profile's
    ``sigma_timing_ms``."""
    max_sigma_ratio: float = 0.5
    """A parameter is estimated only where the flight's own data (without the prior) determine it
    to better than this fraction of its prior sigma; otherwise it is held at the profile's value."""
    max_correlation: float = 0.9
    """Pairs of estimated parameters correlated beyond this are reported as traded off."""
    min_objects: int = 5
    """Fewer usable objects (tracks seen ``min_sightings`` times) than this: refuse to calibrate."""
    cv_folds: int = 4
    """Cross-validation folds, split by time (each object in the fold of its mean sighting time)."""
    min_cv_gain: float = 0.0
    """The calibrated held-out scatter (robust cost) must be below the uncalibrated one by more
    than this fraction, or the calibration is refused."""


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
    frames = sorted(by_frame)
    slot = {f: k for k, f in enumerate(frames)}
    rows = np.flatnonzero([int(f) in slot for f in sightings.frame])
    if rows.size:
        index = np.array([slot[int(f)] for f in sightings.frame[rows]])
        out[rows] = poses.geo.ground_points_of_poses(sightings.uv_px[rows], [by_frame[f] for f in frames], index,
                                                     sightings.point_height_m)[:, :2]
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


ABSORBED_NOTE = (
    "A fixed camera cannot tell its own misalignment from the autopilot's attitude biases during the "
    "flight: the estimate absorbs the roll bias and, in level flight, the pitch and heading biases too "
    "(a heading error and a mount yaw both rotate the footprint). On another flight those biases differ "
    "by about the profile's sigma_attitude_deg / sigma_yaw_deg; keep those sigmas when applying it.")


class BoresightRefused(BoresightError):
    """The flight did not support a calibration that generalises; ``report`` holds the diagnostics."""

    def __init__(self, message: str, report: dict[str, Any]) -> None:
        super().__init__(message)
        self.report = report


def _soft_l1(r: np.ndarray, f_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """``(rho, weight)`` of scipy's ``soft_l1`` loss per residual (m^2 and IRLS weight)."""
    z = (r / f_scale) ** 2
    return 2.0 * f_scale**2 * (np.sqrt(1.0 + z) - 1.0), 1.0 / np.sqrt(1.0 + z)


class _Problem:
    """The scatter of a fixed set of objects as a function of the four parameters (physical
    units: deg, deg, deg, ms); rows of each object contiguous."""

    def __init__(self, sightings: Sightings, poses: _Poses, objects: list[_Object], cal: CalibrationSettings,
                 prior: np.ndarray, prior_sigma: np.ndarray) -> None:
        rows = np.concatenate([o.rows for o in objects])
        offsets = np.cumsum([0] + [len(o.rows) for o in objects])
        self.objects = [_Object(np.arange(a, b), o.stationary)
                        for o, a, b in zip(objects, offsets[:-1], offsets[1:], strict=True)]
        self.sub = Sightings(sightings.states, sightings.frame[rows], sightings.track_id[rows],
                             sightings.uv_px[rows], sightings.t_s[rows], sightings.point_height_m)
        self.poses, self.cal = poses, cal
        self.prior, self.prior_sigma = prior, prior_sigma
        self.n_rows = len(rows)
        self.n_evaluations = 0

    def residuals(self, params: np.ndarray) -> np.ndarray:
        """(2 n_rows,) weighted offsets in metres at ``params``."""
        self.n_evaluations += 1
        ne = locate(self.sub, self.poses.settings, params, poses=self.poses)
        return _residuals(self.sub, ne, self.objects, self.cal, self.n_rows)

    def object_rows(self, k: int) -> np.ndarray:
        """Residual indices (north and east) of object ``k``."""
        r = self.objects[k].rows
        return np.column_stack([2 * r, 2 * r + 1]).reshape(-1)

    def jacobian(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(residuals, (2 n_rows, 4) d residual / d param)`` by forward differences."""
        r = self.residuals(params)
        jac = np.zeros((len(r), 4))
        step = 0.02 * _PARAM_UNIT
        for i in range(4):
            p = params.copy()
            p[i] += step[i]
            jac[:, i] = (self.residuals(p) - r) / step[i]
        return r, jac

    def fit(self, free: list[int], start: np.ndarray, prior_scale_m: float) -> tuple[np.ndarray, Any]:
        """MAP fit of the ``free`` parameters from ``start`` (the others stay at their ``start``
        values); the prior rows are in units of ``prior_scale_m`` (the data's noise)."""
        from scipy.optimize import least_squares

        idx = np.array(free, dtype=int)
        unit = _PARAM_UNIT[idx]

        def params_of(xf: np.ndarray) -> np.ndarray:
            p = start.copy()
            p[idx] = xf * unit
            return p

        def fun(xf: np.ndarray) -> np.ndarray:
            p = params_of(xf)
            prior = prior_scale_m * (p[idx] - self.prior[idx]) / self.prior_sigma[idx]
            return np.concatenate([self.residuals(p), prior])

        result = least_squares(fun, start[idx] / unit, loss="soft_l1", f_scale=self.cal.f_scale_m, diff_step=1e-2,
                               x_scale=1.0, max_nfev=100)
        return params_of(result.x), result


def _robust_scale_m(r: np.ndarray) -> float:
    nz = r[r != 0]
    return max(float(1.4826 * np.median(np.abs(nz))), 1e-3) if len(nz) else 1.0


@dataclass(frozen=True)
class _Observability:
    free: list[int]
    reasons: dict[int, str]
    data_sigma: np.ndarray
    correlation: np.ndarray
    condition_number: float


def _observability(info: np.ndarray, prior_sigma: np.ndarray, cal: CalibrationSettings,
                   held: dict[int, str] | None = None) -> _Observability:
    """Which parameters the flight's data (Fisher information ``info``, physical units) determine:
    hold, one at a time, the worst determined while its data-only sigma exceeds
    ``max_sigma_ratio`` of its prior sigma (see :class:`CalibrationSettings`)."""
    reasons = dict(held or {})
    for i in range(4):
        if i not in reasons and not prior_sigma[i] > 0:
            reasons[i] = "held: its prior sigma is 0 (the profile fixes it)"
    d = np.where(prior_sigma > 0, prior_sigma, 1.0)
    scaled = info * np.outer(d, d)
    eig = np.linalg.eigvalsh(scaled)
    condition = float(eig.max() / eig.min()) if eig.min() > 0 else math.inf
    cov_all = np.linalg.pinv(info)
    sd_all = np.sqrt(np.clip(np.diag(cov_all), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr_all = cov_all / np.outer(sd_all, sd_all)
    data_sigma = np.full(4, math.inf)
    while True:
        free = [i for i in range(4) if i not in reasons]
        if not free:
            break
        sub = info[np.ix_(free, free)]
        try:
            cov = np.linalg.inv(sub)
            sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
            if not np.isfinite(sd).all() or (np.diag(cov) <= 0).any():
                raise np.linalg.LinAlgError
        except np.linalg.LinAlgError:
            cov = np.full((len(free), len(free)), math.inf)
            sd = np.full(len(free), math.inf)
        data_sigma[free] = sd
        ratio = sd / prior_sigma[free]
        k = int(np.argmax(ratio))
        if ratio[k] <= cal.max_sigma_ratio:
            break
        i = free[k]
        partner = ""
        others = [j for j in range(4) if j != i and np.isfinite(corr_all[i, j])]
        if others:
            j = max(others, key=lambda j: abs(corr_all[i, j]))
            if abs(corr_all[i, j]) > cal.max_correlation:
                partner = f"; correlated {corr_all[i, j]:+.2f} with {PARAM_NAMES[j]}"
        unit = "ms" if i == 3 else "deg"
        reasons[i] = (f"held at the profile's value: this flight determines it only to +-{sd[k]:.3g} {unit}, more "
                      f"than {cal.max_sigma_ratio:g} x its prior sigma {prior_sigma[i]:.3g} {unit}{partner}")
    free = [i for i in range(4) if i not in reasons]
    return _Observability(free, reasons, data_sigma, corr_all, condition)


@dataclass(frozen=True)
class BoresightEstimate:
    """Estimated ``[roll, pitch, yaw]`` (deg) and latency (ms) with 1-sigma and covariance (same
    order); ``status[i]`` is ``estimated`` or ``held`` with ``reasons[i]``."""

    values: np.ndarray
    sigma: np.ndarray
    covariance: np.ndarray
    status: tuple[str, ...]
    reasons: tuple[str, ...]
    prior: np.ndarray
    prior_sigma: np.ndarray
    data_sigma: np.ndarray
    data_correlation: np.ndarray
    condition_number: float
    cross_validation: dict[str, Any]
    n_sightings: int
    n_objects: int
    n_stationary: int
    scatter_rms_before_m: float
    scatter_rms_after_m: float
    converged: bool
    message: str
    record: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def start(self) -> np.ndarray:
        return self.prior

    @property
    def estimated(self) -> tuple[str, ...]:
        return tuple(n for n, s in zip(PARAM_NAMES, self.status, strict=True) if s == "estimated")

    def to_json(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return round(float(v), 6) if math.isfinite(v) else None

        traded = [{"a": PARAM_NAMES[i], "b": PARAM_NAMES[j], "correlation": num(self.data_correlation[i, j])}
                  for i in range(4) for j in range(i + 1, 4)
                  if math.isfinite(self.data_correlation[i, j]) and abs(self.data_correlation[i, j]) > 0.9]
        return {
            **{name: num(v) for name, v in zip(PARAM_NAMES, self.values, strict=True)},
            "sigma": {name: num(v) for name, v in zip(PARAM_NAMES, self.sigma, strict=True)},
            "parameters": {name: {"value": num(self.values[i]), "sigma": num(self.sigma[i]), "status": self.status[i],
                                  "reason": self.reasons[i], "prior": num(self.prior[i]),
                                  "prior_sigma": num(self.prior_sigma[i]), "data_only_sigma": num(self.data_sigma[i])}
                           for i, name in enumerate(PARAM_NAMES)},
            "estimated": list(self.estimated),
            "held": [n for n in PARAM_NAMES if n not in self.estimated],
            "covariance": [[num(c) for c in row] for row in self.covariance],
            "data_only_correlation": [[num(c) for c in row] for row in self.data_correlation],
            "traded_off": traded,
            "condition_number": num(self.condition_number),
            "cross_validation": self.cross_validation,
            "start": {name: num(v) for name, v in zip(PARAM_NAMES, self.prior, strict=True)},
            "n_sightings": self.n_sightings,
            "n_objects": self.n_objects,
            "n_stationary_objects": self.n_stationary,
            "scatter_rms_m": {"before": num(self.scatter_rms_before_m), "after": num(self.scatter_rms_after_m)},
            "converged": self.converged,
            "message": self.message,
            "absorbed_biases": ABSORBED_NOTE,
            "record": self.record,
            "units": "degrees; exposure_latency_ms in milliseconds (exposure after the frame time stamp)",
            **self.extra,
        }


def _cross_validate(prob: _Problem, free: list[int], values: np.ndarray, r_at: np.ndarray, jac: np.ndarray,
                    r_before: np.ndarray, scale_m: float, cal: CalibrationSettings) -> dict[str, Any]:
    """K-fold cross-validation split by time: each fold's objects are left out, the free
    parameters refitted on the rest (one Gauss-Newton step from the full-data solution, exact for
    a linear model), and the left-out objects' scatter compared at that refit and at the profile's
    values (the robust ``soft_l1`` cost, as minimised)."""
    t_mean = np.array([float(prob.sub.t_s[o.rows].mean()) for o in prob.objects])
    k = max(2, min(cal.cv_folds, len(prob.objects) // 2))
    folds = np.array_split(np.argsort(t_mean, kind="stable"), k)
    idx = np.array(free, dtype=int)
    _, w = _soft_l1(r_at, cal.f_scale_m)
    out: list[dict[str, Any]] = []
    total_cal = total_before = 0.0
    for fold in folds:
        held_rows = np.concatenate([prob.object_rows(int(j)) for j in fold]) if len(fold) else np.zeros(0, int)
        train = np.ones(len(r_at), bool)
        train[held_rows] = False
        jw = jac[train][:, idx] * np.sqrt(w[train])[:, None]
        rw = r_at[train] * np.sqrt(w[train])
        p_inv = 1.0 / prob.prior_sigma[idx] ** 2
        a = jw.T @ jw / scale_m**2 + np.diag(p_inv)
        g = jw.T @ rw / scale_m**2 + p_inv * (values[idx] - prob.prior[idx])
        p = values.copy()
        p[idx] = values[idx] - np.linalg.solve(a, g)
        r_cal = prob.residuals(p)[held_rows]
        r_b = r_before[held_rows]
        c_cal = float(_soft_l1(r_cal, cal.f_scale_m)[0].sum())
        c_b = float(_soft_l1(r_b, cal.f_scale_m)[0].sum())
        total_cal += c_cal
        total_before += c_b
        span = [round(float(t_mean[fold].min()), 1), round(float(t_mean[fold].max()), 1)] if len(fold) else None
        out.append({"n_objects": len(fold), "t_s": span,
                    "rms_uncalibrated_m": round(float(np.sqrt(np.mean(r_b**2))), 4),
                    "rms_calibrated_m": round(float(np.sqrt(np.mean(r_cal**2))), 4),
                    "robust_cost_uncalibrated": round(c_b, 3), "robust_cost_calibrated": round(c_cal, 3),
                    "refit": {PARAM_NAMES[i]: round(float(p[i]), 6) for i in free}})
    gain = 1.0 - total_cal / total_before if total_before > 0 else 0.0
    return {"split": "by time", "folds": out, "robust_cost_uncalibrated": round(total_before, 3),
            "robust_cost_calibrated": round(total_cal, 3), "gain": round(gain, 4),
            "passed": bool(gain > cal.min_cv_gain), "min_gain": cal.min_cv_gain}


def calibrate_boresight(session_dir: Path, settings: GeoSettings,
                        cal: CalibrationSettings | None = None) -> BoresightEstimate:
    """Estimate the boresight and latency from a session directory (see the module doc).

    Raises :class:`BoresightError` for an unusable record (too few tracks) and
    :class:`BoresightRefused` when no parameter set improves the held-out scatter."""
    from payload_app.geo.frames import GeoOrigin

    cal = cal or CalibrationSettings()
    sightings = load_sightings(session_dir, settings)
    s0 = sightings.states[0]
    origin = GeoOrigin(s0.lat_deg, s0.lon_deg, s0.alt_amsl_m - s0.alt_rel_home_m,
                       geoid_height_m=settings.geoid_height_m)
    prior = np.array([getattr(settings, name) for name in PARAM_NAMES], dtype=float)
    latency_sigma = settings.sigma_timing_ms if cal.latency_prior_sigma_ms is None else cal.latency_prior_sigma_ms
    yaw_sigma = settings.sigma_attitude_deg if settings.sigma_yaw_deg is None else settings.sigma_yaw_deg
    rotation_sigma = cal.prior_sigma_deg or (settings.sigma_attitude_deg, settings.sigma_attitude_deg, yaw_sigma)
    prior_sigma = np.array([*rotation_sigma, latency_sigma], dtype=float)
    poses = _Poses(sightings, settings, origin)
    ne0 = locate(sightings, settings, prior, poses=poses)
    objects0 = _objects(sightings, ne0, cal, merge=False)
    if len(objects0) < cal.min_objects:
        raise BoresightError(f"{session_dir}: only {len(objects0)} track(s) or track pieces seen {cal.min_sightings} "
                             f"times or more (need {cal.min_objects}): too few to calibrate; fly a calibration "
                             "pattern over parked vehicles (config/missions/calibration.plan)")
    safe_sigma = np.where(prior_sigma > 0, prior_sigma, 1e-9)
    # Pass 1: every track on its own (no risk of merging two parked neighbours), all parameters
    # with the prior; pass 2: parked vehicles merged across passes where pass 1 put them within
    # merge_radius_m.
    first = _Problem(sightings, poses, objects0, cal, prior, safe_sigma)
    x1, _ = first.fit([i for i in range(4) if prior_sigma[i] > 0], prior.copy(), prior_scale_m=1.0)
    objects = _objects(sightings, locate(sightings, settings, x1, poses=poses), cal)
    prob = _Problem(sightings, poses, objects, cal, prior, safe_sigma)
    r1, jac1 = prob.jacobian(x1)
    scale_m = _robust_scale_m(r1)
    _, w1 = _soft_l1(r1, cal.f_scale_m)
    jw1 = jac1 * np.sqrt(w1)[:, None]
    info = jw1.T @ jw1 / scale_m**2  # data-only Fisher information (physical units)
    obs = _observability(info, prior_sigma, cal)
    reasons = dict(obs.reasons)
    r_before = prob.residuals(prior)
    cv: dict[str, Any] = {}
    values, result, free = prior.copy(), None, list(obs.free)
    refused: list[dict[str, Any]] = []
    while free:
        start = prior.copy()
        start[free] = x1[free]
        values, result = prob.fit(free, start, prior_scale_m=scale_m)
        r_at, jac = prob.jacobian(values)
        cv = _cross_validate(prob, free, values, r_at, jac, r_before, scale_m, cal)
        if cv["passed"]:
            break
        refused.append({"estimated": [PARAM_NAMES[i] for i in free], "gain": cv["gain"]})
        # Fall back: hold the worst determined of the free parameters and try again.
        ratio = obs.data_sigma[free] / prior_sigma[free]
        worst = free[int(np.argmax(ratio))]
        reasons[worst] = (f"held at the profile's value: with it estimated the held-out scatter did not improve "
                          f"(cross-validation gain {cv['gain']:+.3f})")
        free = [i for i in free if i != worst]
        obs = _observability(info, prior_sigma, cal, held=reasons)
        free = [i for i in free if i in obs.free]
        reasons.update(obs.reasons)
    if not free or result is None:
        report = {"record": str(session_dir), "reasons": {PARAM_NAMES[i]: r for i, r in reasons.items()},
                  "cross_validation": cv, "tried": refused, "n_objects": len(objects)}
        what = ("no parameter is determined by this flight" if not refused else
                "on held-out vehicles no calibrated parameter set scattered less than the profile's values (tried: "
                + "; ".join(f"{', '.join(t['estimated'])}: gain {t['gain']:+.3f}" for t in refused) + ")")
        raise BoresightRefused(f"{session_dir}: calibration refused: {what}; the profile's values stay. Fly a "
                               "calibration pattern over parked vehicles (config/missions/calibration.plan: opposite "
                               "headings, two speeds, a banked orbit)", report)
    r_at, jac = prob.jacobian(values)
    idx = np.array(free, dtype=int)
    _, w = _soft_l1(r_at, cal.f_scale_m)
    jw = jac[:, idx] * np.sqrt(w)[:, None]
    p_inv = np.diag(1.0 / prior_sigma[idx] ** 2)
    a = jw.T @ jw / scale_m**2 + p_inv
    cov_f = np.linalg.inv(a)
    # Sightings of one object are not independent (GNSS and attitude errors correlate over a pass):
    # a cluster-robust (sandwich) covariance by object, taken per parameter where it is larger.
    rw = r_at * np.sqrt(w)
    scores = np.array([jw[prob.object_rows(k)].T @ rw[prob.object_rows(k)] / scale_m**2
                       for k in range(len(prob.objects))]).reshape(-1, len(idx))
    sandwich = cov_f @ (scores.T @ scores + p_inv) @ cov_f
    # Errors that drift over the flight (GNSS over a minute, attitude biases) are shared by the
    # vehicles seen in one pass: the spread of the leave-one-time-block-out refits (a jackknife)
    # is a floor too.
    refits = np.array([[f["refit"][PARAM_NAMES[i]] for i in free] for f in cv["folds"]], dtype=float)
    k_folds = len(refits)
    jackknife = (k_folds - 1) / k_folds * ((refits - refits.mean(axis=0)) ** 2).sum(axis=0)
    inflate = np.sqrt(np.maximum.reduce([np.ones(len(idx)), np.diag(sandwich) / np.diag(cov_f),
                                         jackknife / np.diag(cov_f)]))
    cov_f = cov_f * np.outer(inflate, inflate)
    # Held parameters are uncertain by their prior sigma: propagate that into the estimated ones
    # (a "consider" covariance: a held latency that is really off biases the pitch fitted with it).
    hdx = np.array([i for i in range(4) if i not in free], dtype=int)
    covariance = np.diag(prior_sigma**2)
    if len(hdx):
        jh = jac[:, hdx] * np.sqrt(w)[:, None]
        sens = -np.linalg.solve(a, jw.T @ jh / scale_m**2)  # d free estimate / d held value
        sigma_h = np.diag(prior_sigma[hdx] ** 2)
        cov_f = cov_f + sens @ sigma_h @ sens.T
        covariance[np.ix_(idx, hdx)] = sens @ sigma_h
        covariance[np.ix_(hdx, idx)] = (sens @ sigma_h).T
    covariance[np.ix_(idx, idx)] = cov_f
    sigma = np.sqrt(np.diag(covariance))
    status = tuple("estimated" if i in free else "held" for i in range(4))
    why = tuple(reasons.get(i, f"estimated: determined to +-{obs.data_sigma[i]:.3g} by the data alone "
                            f"(prior +-{prior_sigma[i]:.3g})") for i in range(4))

    def rms(r: np.ndarray) -> float:
        return float(np.sqrt(np.mean(r**2))) if len(r) else float("nan")

    held_names = [PARAM_NAMES[i] for i in range(4) if i not in free]
    message = f"{result.message}; estimated {', '.join(PARAM_NAMES[i] for i in free)}" + (
        f"; held {', '.join(held_names)} at the profile's values" if held_names else "")
    return BoresightEstimate(values, sigma, covariance, status, why, prior, prior_sigma, obs.data_sigma,
                             obs.correlation, obs.condition_number, cv, prob.n_rows, len(objects),
                             sum(o.stationary for o in objects), rms(r_before), rms(r_at), bool(result.success),
                             message, str(session_dir),
                             extra={"n_sightings_in_record": len(sightings), "noise_scale_m": round(scale_m, 4),
                                    "fallbacks": refused, "n_evaluations": first.n_evaluations + prob.n_evaluations})
