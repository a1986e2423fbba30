"""Score a SITL run: geolocation accuracy, h_acc honesty, coverage and multi-target tracking metrics.

Inputs (:mod:`payload_app.track.run_files`): ``truth.geojson``, ``reports.geojson`` and the optional
``detections.geojson`` and ``detection_intervals.json`` of a run directory. Truth at a time
(:mod:`payload_app.track.truth_index`): a vehicle is ground truth only in frames where it is listed,
never across a gap. Tracking metrics: :mod:`payload_app.track.mot`.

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
"""

from __future__ import annotations

import json
import math
from collections import Counter, defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from payload_app.track.mot import mot_metrics, trackeval_data
from payload_app.track.run_files import PointSeries, RunData, load_run
from payload_app.track.truth_index import TruthIndex

H_ACC_95_FACTOR = 2.45
"""sqrt(chi2.ppf(0.95, 2)) = 2.448: a 1-sigma circular h_acc times this holds 95 % of the errors."""
PRECISION_RADIUS_M = 5.0
"""Radius of precision@5 m and recall@5 m."""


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
