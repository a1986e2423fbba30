"""What a boresight calibration would have done to a SITL run's reports, scored against its truth.

``python -m sitl.boresight_check RUN_DIR BORESIGHT.json`` takes a finished ``sitl run`` directory
(``truth.geojson``, ``reports.geojson``, ``state/sessions/<session>/record.sqlite``) and a file
written by ``payload-app calibrate boresight`` (from this run or, to judge it fairly, from another
flight), and scores the run's track reports twice with the project's own scorer
(:func:`payload_app.track.evaluate.score_run`): as flown, and moved by what the calibration changes.

A report of track ``k`` at frame time ``t`` is moved by the difference between the ground points
of that track's latest associated box at or before ``t``, located with the calibrated and with the
flown ``[geo]`` settings (the record's own, from its manifest) at that frame's recorded pose. A
boresight and latency correction is a smooth shift of every measurement, which a converged track
filter passes on to its state, so this replays the calibration on exactly the same detections
(no second real-time flight, whose load-dependent frame drops would differ). Reports of tracks
that never had a located box keep their position. It is a first-order replay: the tracker's
associations are those of the flight.

``--biases-of OTHER/truth_errors.json`` swaps the attitude biases: each recorded attitude loses
this run's realised roll, pitch and heading biases (its own ``truth_errors.json``) and gains the
other run's at the same sim time, and both scorings use those poses. That asks what the
calibration does on a flight whose autopilot biases it has not absorbed (another ``--seed``)
with the same detections.

Output: a table and ``--json FILE`` with ``flown`` and ``calibrated`` metrics (observed and
coasting reports apart, as ``eval-track``) and the per-detection error of the associated boxes
against the nearest visible truth vehicle, both ways.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sqlite3
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from payload_app.geo.boresight import locate
from payload_app.geo.boresight_data import (
    PARAM_NAMES,
    Sightings,
    load_sightings,
    read_boresight_file,
    record_geo_settings,
)
from payload_app.geo.frames import GeoOrigin, geodetic_to_ned
from payload_app.geo.settings import GeoSettings
from payload_app.track.evaluate import score_run
from payload_app.track.run_files import REPORT_MSG_TYPE, load_run


def _session(run_dir: Path) -> Path:
    sessions = sorted((run_dir / "state" / "sessions").glob("*/record.sqlite"))
    if not sessions:
        raise SystemExit(f"{run_dir}: no state/sessions/*/record.sqlite")
    return sessions[-1].parent


def _frame_unix(session: Path) -> dict[float, float]:
    with sqlite3.connect(f"file:{session / 'record.sqlite'}?mode=ro", uri=True) as db:
        rows = db.execute("SELECT t_boot_ms, t_unix_s FROM frame_sets WHERE t_boot_ms IS NOT NULL "
                          "AND t_unix_s IS NOT NULL").fetchall()
    return {round(float(b), 3): float(u) for b, u in rows}


def _bias_series(truth_errors: Path) -> tuple[np.ndarray, np.ndarray]:
    """(T,) sim times and (T, 3) roll, pitch, heading biases (deg) of a run's ``truth_errors.json``."""
    tel = json.loads(truth_errors.read_text())["telemetry"]
    biases = np.column_stack([tel["roll_bias_deg"], tel["pitch_bias_deg"], tel["heading_bias_deg"]])
    return np.asarray(tel["t_sim_s"], dtype=float), biases


def rebiased(sightings: Sightings, t_sim_s: np.ndarray, own: Path, other: Path) -> Sightings:
    """The sightings with each pose's attitude biases swapped: the run's own (``own``
    truth_errors.json) taken out of the recorded Euler angles and another run's (``other``) put
    in, as the autopilot stub adds them. ``t_sim_s``: sim time of each state (NaN: unchanged)."""
    from scipy.spatial.transform import Rotation

    t_own, b_own = _bias_series(own)
    t_other, b_other = _bias_series(other)
    states = []
    for state, t in zip(sightings.states, t_sim_s, strict=True):
        if not np.isfinite(t):
            states.append(state)
            continue
        d = np.array([np.interp(t, t_other, b_other[:, k]) - np.interp(t, t_own, b_own[:, k]) for k in range(3)])
        rot = Rotation.from_quat(state.q_ned_frd, scalar_first=True)
        rpy = rot.as_euler("ZYX", degrees=True)[::-1] + d
        q = Rotation.from_euler("ZYX", rpy[::-1], degrees=True).as_quat(scalar_first=True)
        states.append(dataclasses.replace(state, q_ned_frd=(float(q[0]), float(q[1]), float(q[2]), float(q[3]))))
    return dataclasses.replace(sightings, states=states)


def shifted_reports(run_dir: Path, flown: GeoSettings, calibrated: GeoSettings,
                    biases_of: Path | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """(the reports GeoJSON moved by the calibration, per-detection errors both ways).

    ``biases_of``: another run's ``truth_errors.json``: both scorings then use this run's detections
    with that run's attitude biases instead of its own (a flight with other biases)."""
    session = _session(run_dir)
    sightings = load_sightings(session, flown)
    s0 = sightings.states[0]
    origin = GeoOrigin(s0.lat_deg, s0.lon_deg, s0.alt_amsl_m - s0.alt_rel_home_m)
    p_flown = np.array([getattr(flown, n) for n in PARAM_NAMES])
    p_cal = np.array([getattr(calibrated, n) for n in PARAM_NAMES])
    unix = _frame_unix(session)
    t_unix = np.array([unix.get(round(sightings.states[f].t_boot_ms, 3), np.nan) for f in sightings.frame])
    ne_flown = locate(sightings, flown, p_flown, origin=origin)
    used = sightings
    if biases_of is not None:
        truth_t = json.loads((run_dir / "truth.geojson").read_text())["features"]
        sim_of_unix = {round(float(f["properties"]["t_unix_s"]), 2): float(f["properties"]["t_sim_s"]) for f in truth_t}
        state_unix = [unix.get(round(st.t_boot_ms, 3), np.nan) for st in sightings.states]
        t_sim = np.array([sim_of_unix.get(round(float(u), 2), np.nan) if np.isfinite(u) else np.nan
                          for u in state_unix])
        used = rebiased(sightings, t_sim, run_dir / "truth_errors.json", biases_of)
    ne_a = locate(used, flown, p_flown, origin=origin)
    ne_b = locate(used, flown, p_cal, origin=origin)
    shift = ne_b - ne_flown
    shift_uncal = ne_a - ne_flown
    doc, moved = _moved(run_dir, sightings, t_unix, shift)
    doc_uncal, _ = _moved(run_dir, sightings, t_unix, shift_uncal)
    # Per detection: the associated boxes against the nearest visible truth vehicle of their frame.
    truth = json.loads((run_dir / "truth.geojson").read_text())
    by_time: dict[float, list[np.ndarray]] = {}
    for t in truth["features"]:
        if t["properties"].get("visible"):
            lon, lat, alt = t["geometry"]["coordinates"]
            by_time.setdefault(round(float(t["properties"]["t_unix_s"]), 2), []).append(
                geodetic_to_ned(lat, lon, alt, origin)[:2])
    err_a, err_b = [], []
    for k, tu in enumerate(t_unix):
        pts = by_time.get(round(float(tu), 2)) if np.isfinite(tu) else None
        if not pts or not np.isfinite(ne_a[k]).all():
            continue
        v = np.array(pts)
        da = np.hypot(*(v - ne_a[k]).T)
        j = int(np.argmin(da))
        if da[j] > 10.0:
            continue
        err_a.append(float(da[j]))
        err_b.append(float(np.hypot(*(v[j] - ne_b[k]))))

    def stats(e: list[float]) -> dict[str, Any]:
        a = np.asarray(e)
        return {"n": int(a.size), "cep50_m": round(float(np.median(a)), 3) if a.size else None,
                "r95_m": round(float(np.percentile(a, 95)), 3) if a.size else None,
                "precision_5m": round(float(np.mean(a <= 5.0)), 3) if a.size else None}

    return doc, {"reports_moved": moved, "detections_flown": stats(err_a), "detections_calibrated": stats(err_b),
                 "uncalibrated_reports": doc_uncal}


def _moved(run_dir: Path, sightings: Sightings, t_unix: np.ndarray, shift: np.ndarray) -> tuple[dict[str, Any], int]:
    """The run's reports GeoJSON with each track report moved by its track's latest ``shift``."""
    by_track: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for tid in np.unique(sightings.track_id):
        rows = np.flatnonzero((sightings.track_id == tid) & np.isfinite(shift).all(axis=1) & np.isfinite(t_unix))
        order = rows[np.argsort(t_unix[rows])]
        by_track[int(tid)] = (t_unix[order], shift[order])
    doc = json.loads((run_dir / "reports.geojson").read_text())
    lat_m = 1.0 / 111_194.9
    moved = 0
    for f in doc["features"]:
        p = f["properties"]
        if p.get("msg_type") != REPORT_MSG_TYPE or p.get("track_id") not in by_track:
            continue
        ts, sh = by_track[int(p["track_id"])]
        k = int(np.searchsorted(ts, float(p["t_unix_s"]) + 1e-4, side="right")) - 1
        if k < 0:
            continue
        lon, lat = f["geometry"]["coordinates"][:2]
        dn, de = sh[k]
        f["geometry"]["coordinates"][0] = lon + de * lat_m / np.cos(np.radians(lat))
        f["geometry"]["coordinates"][1] = lat + dn * lat_m
        moved += 1
    return doc, moved


def check(run_dir: Path, boresight_file: Path, biases_of: Path | None = None) -> dict[str, Any]:
    """Both scorings of ``run_dir`` (see the module doc); ``biases_of``: see :func:`shifted_reports`."""
    session = _session(run_dir)
    flown = record_geo_settings(session)
    if flown is None:
        raise SystemExit(f"{session}/manifest.json: no [geo] settings recorded")
    values = read_boresight_file(boresight_file)
    calibrated = flown.model_copy(update=values)
    doc, det = shifted_reports(run_dir, flown, calibrated, biases_of)
    doc_before = det.pop("uncalibrated_reports")

    def score(reports: dict[str, Any]) -> dict[str, Any]:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp)
            shutil.copy(run_dir / "truth.geojson", out / "truth.geojson")
            (out / "reports.geojson").write_text(json.dumps(reports))
            return score_run(load_run(out))

    after = score(doc)
    before = score(doc_before) if biases_of is not None else score_run(load_run(run_dir))

    def pick(m: dict[str, Any]) -> dict[str, Any]:
        keys = ("n", "cep50_m", "r95_m", "precision_5m", "h_acc_calibration", "recall_5m", "purity")
        return {part: {k: m[part].get(k) for k in keys} for part in ("reports", "coasting")}

    return {"run": str(run_dir), "boresight_file": str(boresight_file),
            "flown": {n: getattr(flown, n) for n in PARAM_NAMES}, "calibrated": values,
            "attitude_biases_of": str(biases_of) if biases_of else None,
            "metrics_flown": pick(before), "metrics_calibrated": pick(after), **det}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="score a SITL run's reports as flown and as a boresight calibration "
                                            "would have moved them")
    p.add_argument("run_dir", type=Path)
    p.add_argument("boresight_file", type=Path)
    p.add_argument("--json", type=Path, default=None, help="write the result here too")
    p.add_argument("--biases-of", type=Path, default=None, metavar="TRUTH_ERRORS_JSON",
                   help="another run's truth_errors.json: score this run's detections as if flown with that "
                        "run's attitude biases (roll, pitch, heading) instead of its own")
    args = p.parse_args(argv)
    result = check(args.run_dir, args.boresight_file, args.biases_of)
    text = json.dumps(result, indent=1)
    if args.json is not None:
        args.json.write_text(text + "\n")
    a, b = result["metrics_flown"]["reports"], result["metrics_calibrated"]["reports"]
    print(text)
    print(f"observed reports: CEP50 {a['cep50_m']:.2f} -> {b['cep50_m']:.2f} m, R95 {a['r95_m']:.2f} -> "
          f"{b['r95_m']:.2f} m, precision@5m {a['precision_5m']:.3f} -> {b['precision_5m']:.3f} (n {a['n']})",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
