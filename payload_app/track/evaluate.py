"""Score a SITL run: geolocation accuracy and multi-target tracking metrics (TrackEval).

Inputs in the run directory (GeoJSON FeatureCollections of Point features, coordinates
``[lon_deg, lat_deg(, alt_m)]``):

* ``truth.geojson``: one point per vehicle per frame time, properties ``vehicle_id``, ``t_unix_s``;
* ``reports.geojson``: one point per received report, properties ``track_id``, ``t_unix_s``
  (``h_acc_m`` optional). The ground tool's file mixes message types: when features carry
  ``msg_type``, only ``PAYLOAD_TRACK_REPORT`` (every track, with its id) is scored; features
  without a track id, final ``lost`` reports and ``coasting`` reports are skipped (truth lists
  only the vehicles visible in each frame, and a coasting track is a prediction outside the
  camera footprint: scoring it would count every vehicle that left the view as a false alarm);
* ``detections.geojson`` (optional): single geolocated detections, property ``t_unix_s``.

Positions are compared in a local north/east frame (pymap3d) about the first truth point.
Geolocation errors compare each point with the truth interpolated at the point's own time and
take the nearest vehicle within ``gate_m`` (farther points count as false alarms): CEP50 is the
median horizontal error, R95 the 95th percentile.

Tracking metrics run on the truth frame times. At each time a track is present when it has a
report in ``(t - hold_s, t + tol]`` (the picture the ground station shows); its similarity to a
vehicle is ``clip(1 - d / sim_zero_m, 0, 1)`` with ``d`` the distance between the report and that
vehicle's truth at the report's own time. CLEAR (MOTA) and Identity (IDF1) use similarity >= 0.5
(d <= 2.5 m by default); HOTA averages over TrackEval's thresholds.
:func:`score_perfect_identities` gives every matched report its vehicle's id: the ceiling that
the same positions reach with perfect association.
"""

from __future__ import annotations

import contextlib
import json
import sys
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


class EvalInputError(ValueError):
    """A run directory whose files cannot be scored; the message names file and feature."""


@dataclass(frozen=True)
class PointSeries:
    """Points of one file: ``t_unix_s``, ``ids`` (vehicle or track id, -1 if none), ``ne_m`` (N, 2)."""

    t_unix_s: np.ndarray
    ids: np.ndarray
    ne_m: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray

    def __len__(self) -> int:
        return len(self.t_unix_s)


@dataclass(frozen=True)
class RunData:
    truth: PointSeries
    reports: PointSeries
    detections: PointSeries | None
    origin_lat_lon: tuple[float, float]


REPORT_MSG_TYPE = "PAYLOAD_TRACK_REPORT"
SKIPPED_STATES = ("lost", "coasting")


def _is_scored_report(props: dict[str, Any], msg_type: str) -> bool:
    return (props.get("msg_type", msg_type) == msg_type and props.get("track_id") is not None
            and props.get("state") not in SKIPPED_STATES)


def _read_features(
    path: Path, id_key: str | None, report_msg_type: str | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Times, ids, latitudes, longitudes of a file's Point features (reports filtered, see module doc)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise EvalInputError(f"{path}: file not found") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise EvalInputError(f"{path}: not readable GeoJSON: {exc}") from None
    features = doc.get("features") if isinstance(doc, dict) else None
    if not isinstance(features, list):
        raise EvalInputError(f"{path}: expected a FeatureCollection with a 'features' list")
    t, ids, lat, lon = [], [], [], []
    for i, feat in enumerate(features):
        try:
            props = feat["properties"]
            if report_msg_type is not None and not _is_scored_report(props, report_msg_type):
                continue
            geom = feat["geometry"]
            if geom["type"] != "Point":
                raise EvalInputError(f"{path}: feature {i}: geometry {geom['type']!r}; only Point is scored")
            t.append(float(props["t_unix_s"]))
            ids.append(int(props[id_key]) if id_key is not None else -1)
            lon.append(float(geom["coordinates"][0]))
            lat.append(float(geom["coordinates"][1]))
        except (KeyError, TypeError, IndexError, ValueError) as exc:
            if isinstance(exc, EvalInputError):
                raise
            need = f"properties t_unix_s{', ' + id_key if id_key else ''} and Point coordinates"
            raise EvalInputError(f"{path}: feature {i}: missing or bad {exc}; needs {need}") from None
    return np.array(t, dtype=float), np.array(ids, dtype=int), np.array(lat, dtype=float), np.array(lon, dtype=float)


def _series(raw: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], lat0: float, lon0: float) -> PointSeries:
    t, ids, lat, lon = raw
    n, e, _ = pymap3d.geodetic2ned(lat, lon, np.zeros_like(lat), lat0, lon0, 0.0)
    order = np.argsort(t, kind="stable")
    ne = np.column_stack([np.atleast_1d(n), np.atleast_1d(e)]).reshape(-1, 2)
    return PointSeries(t[order], ids[order], ne[order], lat[order], lon[order])


def load_run(run_dir: str | Path, report_msg_type: str = REPORT_MSG_TYPE) -> RunData:
    """Read ``truth.geojson``, ``reports.geojson`` and the optional ``detections.geojson``."""
    run = Path(run_dir)
    truth_raw = _read_features(run / TRUTH_FILE, "vehicle_id")
    if len(truth_raw[0]) == 0:
        raise EvalInputError(f"{run / TRUTH_FILE}: no truth points")
    lat0, lon0 = float(truth_raw[2][0]), float(truth_raw[3][0])
    reports = _series(_read_features(run / REPORTS_FILE, "track_id", report_msg_type), lat0, lon0)
    det_path = run / DETECTIONS_FILE
    detections = _series(_read_features(det_path, None), lat0, lon0) if det_path.exists() else None
    return RunData(_series(truth_raw, lat0, lon0), reports, detections, (lat0, lon0))


class TruthIndex:
    """Per-vehicle truth trajectories for interpolation at arbitrary times."""

    def __init__(self, truth: PointSeries) -> None:
        self._tracks = []
        for vid in np.unique(truth.ids):
            sel = truth.ids == vid
            self._tracks.append((int(vid), truth.t_unix_s[sel], truth.ne_m[sel]))

    def at(self, t_unix_s: float) -> tuple[np.ndarray, np.ndarray]:
        """``(vehicle_ids (V,), ne_m (V, 2))`` at a time, for vehicles whose time span covers it."""
        ids, pos = [], []
        for vid, ts, ne in self._tracks:
            if ts[0] - 1e-6 <= t_unix_s <= ts[-1] + 1e-6:
                ids.append(vid)
                pos.append([np.interp(t_unix_s, ts, ne[:, 0]), np.interp(t_unix_s, ts, ne[:, 1])])
        return np.array(ids, dtype=int), np.array(pos, dtype=float).reshape(-1, 2)


def nearest_errors(points: PointSeries, truth: PointSeries, gate_m: float) -> tuple[np.ndarray, int]:
    """Horizontal error of each point to the nearest vehicle at its time; ``(errors, n_beyond_gate)``."""
    index = TruthIndex(truth)
    errors, beyond = [], 0
    for t, ne in zip(points.t_unix_s, points.ne_m, strict=True):
        _, pos = index.at(float(t))
        d = np.hypot(*(pos - ne).T) if len(pos) else np.array([np.inf])
        if d.min() <= gate_m:
            errors.append(float(d.min()))
        else:
            beyond += 1
    return np.array(errors), beyond


def accuracy(errors: np.ndarray) -> dict[str, float | int]:
    if len(errors) == 0:
        return {"n": 0, "cep50_m": float("nan"), "r95_m": float("nan"), "rms_m": float("nan")}
    return {
        "n": len(errors),
        "cep50_m": float(np.median(errors)),
        "r95_m": float(np.percentile(errors, 95)),
        "rms_m": float(np.sqrt(np.mean(errors**2))),
    }


def _timesteps(truth: PointSeries) -> np.ndarray:
    return np.unique(np.round(truth.t_unix_s, 6))


def trackeval_data(
    run: RunData, hold_s: float = 1.0, sim_zero_m: float = 5.0, perfect_ids: bool = False
) -> dict[str, Any]:
    """TrackEval's per-sequence dict (ids remapped to 0..n-1) built as in the module docstring."""
    times = _timesteps(run.truth)
    tol = 0.5 * float(np.median(np.diff(times))) if len(times) > 1 else 1e-3
    rep = run.reports
    index = TruthIndex(run.truth)
    distances: dict[int, dict[int, float]] = {}  # report index -> vehicle id -> metres, at report time

    def report_distances(k: int) -> dict[int, float]:
        if k not in distances:
            ids_at, pos_at = index.at(float(rep.t_unix_s[k]))
            d = np.hypot(*(pos_at - rep.ne_m[k]).T) if len(ids_at) else np.zeros(0)
            distances[k] = dict(zip(ids_at.tolist(), np.atleast_1d(d).tolist(), strict=True))
        return distances[k]

    gt_ids_t, tr_ids_t, sims_t = [], [], []
    fake_id = int(rep.ids.max()) + 1_000_000 if len(rep) else 1_000_000
    for t in times:
        vids, _ = index.at(float(t))
        window = np.flatnonzero((rep.t_unix_s > t - hold_s) & (rep.t_unix_s <= t + tol))
        latest: dict[int, int] = {}
        for k in window:  # time-ordered: the last one per track wins
            latest[int(rep.ids[k])] = int(k)
        tids = np.array(sorted(latest), dtype=int)
        sim = np.zeros((len(vids), len(tids)))
        for j, tid in enumerate(tids):
            d_by_vid = report_distances(latest[int(tid)])
            for i, vid in enumerate(vids):
                d = d_by_vid.get(int(vid), np.inf)
                sim[i, j] = float(np.clip(1.0 - d / sim_zero_m, 0.0, 1.0))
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


def score_run(run: RunData, hold_s: float = 1.0, sim_zero_m: float = 5.0, gate_m: float = 10.0) -> dict[str, Any]:
    """Every metric of a run: accuracy of detections and reports, MOT metrics, and the ceiling."""
    rep_err, rep_far = nearest_errors(run.reports, run.truth, gate_m)
    out: dict[str, Any] = {
        "reports": {**accuracy(rep_err), "beyond_gate": rep_far},
        "tracking": mot_metrics(trackeval_data(run, hold_s, sim_zero_m)),
        "tracking_perfect_ids": score_perfect_identities(run, hold_s, sim_zero_m),
        "params": {"hold_s": hold_s, "sim_zero_m": sim_zero_m, "gate_m": gate_m},
        "counts": {"truth_points": len(run.truth), "reports": len(run.reports),
                   "vehicles": len(np.unique(run.truth.ids)), "tracks": len(np.unique(run.reports.ids))},
    }
    if run.detections is not None:
        det_err, det_far = nearest_errors(run.detections, run.truth, gate_m)
        out["detections"] = {**accuracy(det_err), "beyond_gate": det_far}
    return out


def score_perfect_identities(run: RunData, hold_s: float = 1.0, sim_zero_m: float = 5.0) -> dict[str, float]:
    """MOT metrics of the same reports with every matched report relabelled to its vehicle's id."""
    return mot_metrics(trackeval_data(run, hold_s, sim_zero_m, perfect_ids=True))


def format_table(metrics: dict[str, Any]) -> str:
    """A plain-text summary table."""
    from tabulate import tabulate

    rows: list[Sequence[Any]] = []
    for name in ("detections", "reports"):
        if name in metrics:
            m = metrics[name]
            rows.append([f"{name} CEP50 / R95 (m)", f"{m['cep50_m']:.2f} / {m['r95_m']:.2f}", f"n={m['n']}"])
    trk, ceil = metrics["tracking"], metrics["tracking_perfect_ids"]
    for key in ("MOTA", "IDF1", "HOTA", "IDSW"):
        rows.append([key, f"{trk[key]:.3f}", f"ceiling {ceil[key]:.3f}"])
    return str(tabulate(rows, headers=["metric", "value", "note"]))


def plot_run(run: RunData, path: str | Path, gate_m: float = 10.0) -> None:
    """PNG: truth vs reported tracks on the ground (left), error histograms (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_map, ax_hist) = plt.subplots(1, 2, figsize=(13, 6))
    for vid in np.unique(run.truth.ids):
        sel = run.truth.ids == vid
        ax_map.plot(run.truth.ne_m[sel, 1], run.truth.ne_m[sel, 0], "-", color="0.6", lw=3, alpha=0.6)
    cmap = plt.get_cmap("tab20")
    for k, tid in enumerate(np.unique(run.reports.ids)):
        sel = run.reports.ids == tid
        ax_map.plot(run.reports.ne_m[sel, 1], run.reports.ne_m[sel, 0], ".", ms=3, color=cmap(k % 20))
    ax_map.set(xlabel="east (m)", ylabel="north (m)", title="truth (grey) vs reported tracks", aspect="equal")
    bins = np.linspace(0.0, gate_m, 41)
    series = [("reports", run.reports)] + ([("detections", run.detections)] if run.detections is not None else [])
    for name, pts in series:
        err, _ = nearest_errors(pts, run.truth, gate_m)
        if len(err):
            ax_hist.hist(err, bins=bins, alpha=0.6, label=f"{name}: CEP50 {np.median(err):.2f} m")
    ax_hist.set(xlabel="horizontal error (m)", ylabel="count", title="geolocation error")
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
