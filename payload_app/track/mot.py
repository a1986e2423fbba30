"""Multi-target tracking metrics of a run (TrackEval's CLEAR, Identity and HOTA) from its observed reports.

**Tracking metrics** (TrackEval's CLEAR, Identity, HOTA) use the observed reports. At each frame
time a track is present when it has a report in ``(t - hold_s, t + tol]`` (the picture the ground
station shows); its similarity to a visible vehicle is ``clip(1 - d / sim_zero_m, 0, 1)`` with
``d`` the distance between the report and that vehicle's truth at the report's own time. CLEAR
(MOTA) and Identity (IDF1) use similarity >= 0.5 (d <= 2.5 m by default); HOTA averages over
TrackEval's thresholds. ``trackeval_data(..., perfect_ids=True)`` gives every matched report its
vehicle's id: the ceiling that the same positions reach with perfect association.
"""

from __future__ import annotations

import contextlib
import sys
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from payload_app.track.run_files import RunData
from payload_app.track.truth_index import TruthIndex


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
