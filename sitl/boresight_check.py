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

Output: a table and ``--json FILE`` with ``flown`` and ``calibrated`` metrics (observed and
coasting reports apart, as ``eval-track``) and the per-detection error of the associated boxes
against the nearest visible truth vehicle, both ways.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sqlite3
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from payload_app.geo.boresight import PARAM_NAMES, load_sightings, locate, read_boresight_file, record_geo_settings
from payload_app.geo.frames import GeoOrigin, geodetic_to_ned
from payload_app.geo.settings import GeoSettings
from payload_app.track.evaluate import REPORT_MSG_TYPE, load_run, score_run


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


def shifted_reports(run_dir: Path, flown: GeoSettings,
                    calibrated: GeoSettings) -> tuple[dict[str, Any], dict[str, Any]]:
    """(the reports GeoJSON moved by the calibration, per-detection errors both ways)."""
    session = _session(run_dir)
    sightings = load_sightings(session, flown)
    s0 = sightings.states[0]
    origin = GeoOrigin(s0.lat_deg, s0.lon_deg, s0.alt_amsl_m - s0.alt_rel_home_m)
    p_flown = np.array([getattr(flown, n) for n in PARAM_NAMES])
    p_cal = np.array([getattr(calibrated, n) for n in PARAM_NAMES])
    ne_a = locate(sightings, flown, p_flown, origin=origin)
    ne_b = locate(sightings, flown, p_cal, origin=origin)
    shift = ne_b - ne_a
    unix = _frame_unix(session)
    t_unix = np.array([unix.get(round(sightings.states[f].t_boot_ms, 3), np.nan) for f in sightings.frame])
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

    return doc, {"reports_moved": moved, "detections_flown": stats(err_a), "detections_calibrated": stats(err_b)}


def check(run_dir: Path, boresight_file: Path) -> dict[str, Any]:
    """Both scorings of ``run_dir`` (see the module doc)."""
    session = _session(run_dir)
    flown = record_geo_settings(session)
    if flown is None:
        raise SystemExit(f"{session}/manifest.json: no [geo] settings recorded")
    values = read_boresight_file(boresight_file)
    calibrated = flown.model_copy(update=values)
    doc, det = shifted_reports(run_dir, flown, calibrated)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        shutil.copy(run_dir / "truth.geojson", out / "truth.geojson")
        (out / "reports.geojson").write_text(json.dumps(doc))
        after = score_run(load_run(out))
    before = score_run(load_run(run_dir))

    def pick(m: dict[str, Any]) -> dict[str, Any]:
        keys = ("n", "cep50_m", "r95_m", "precision_5m", "h_acc_calibration", "recall_5m", "purity")
        return {part: {k: m[part].get(k) for k in keys} for part in ("reports", "coasting")}

    return {"run": str(run_dir), "boresight_file": str(boresight_file),
            "flown": {n: getattr(flown, n) for n in PARAM_NAMES}, "calibrated": values,
            "metrics_flown": pick(before), "metrics_calibrated": pick(after), **det}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="score a SITL run's reports as flown and as a boresight calibration "
                                            "would have moved them")
    p.add_argument("run_dir", type=Path)
    p.add_argument("boresight_file", type=Path)
    p.add_argument("--json", type=Path, default=None, help="write the result here too")
    args = p.parse_args(argv)
    result = check(args.run_dir, args.boresight_file)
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
