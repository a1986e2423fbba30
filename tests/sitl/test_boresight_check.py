"""``python -m sitl.boresight_check``: a calibration replayed on a run's reports, scored against its truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from payload_app.geo.boresight import locate
from payload_app.geo.boresight_data import PARAM_NAMES, load_sightings
from payload_app.geo.frames import GeoOrigin, ned_to_geodetic
from sitl.boresight_check import _frame_unix, main
from tests.geo.boresight_record import sitl_like_geo, write_record

MISALIGNMENT = (0.4, -0.5, 0.6)


def _run_dir(tmp_path: Path) -> Path:
    """A synthetic record flown uncalibrated with a misaligned camera, its reports (each
    associated box located as flown) and its truth (each track's true position, every frame)."""
    run = tmp_path / "run"
    session = run / "state" / "sessions" / "s1"
    geo = sitl_like_geo()
    write_record(session, geo, MISALIGNMENT, 0.0, n_parked=8)
    manifest = session / "manifest.json"
    doc = json.loads(manifest.read_text()) if manifest.exists() else {}
    doc["config"] = {"geo": geo.model_dump(mode="json")}
    manifest.write_text(json.dumps(doc))
    sightings = load_sightings(session, geo)
    s0 = sightings.states[0]
    origin = GeoOrigin(s0.lat_deg, s0.lon_deg, s0.alt_amsl_m - s0.alt_rel_home_m)
    flown = locate(sightings, geo, np.zeros(4), origin=origin)
    true = locate(sightings, geo, np.array([*MISALIGNMENT, 0.0]), origin=origin)
    unix = _frame_unix(session)
    t = [unix[round(sightings.states[f].t_boot_ms, 3)] for f in sightings.frame]

    def point(ne: np.ndarray) -> list[float]:
        lat, lon, alt = ned_to_geodetic(np.array([ne[0], ne[1], 0.0]), origin)
        return [float(lon), float(lat), float(alt)]

    centre = {int(k): true[sightings.track_id == k].mean(axis=0) for k in np.unique(sightings.track_id)}
    reports = [{"type": "Feature", "geometry": {"type": "Point", "coordinates": point(flown[k])},
                "properties": {"msg_type": "PAYLOAD_TRACK_REPORT", "track_id": int(sightings.track_id[k]),
                               "t_unix_s": t[k], "h_acc_m": 2.0, "state": "updated"}}
               for k in range(len(t))]
    truth = [{"type": "Feature",
              "geometry": {"type": "Point", "coordinates": point(centre[int(sightings.track_id[k])])},
              "properties": {"vehicle_id": int(sightings.track_id[k]), "t_unix_s": t[k], "visible": True,
                             "t_sim_s": t[k] - t[0]}}
             for k in range(len(t))]
    for name, features in (("reports", reports), ("truth", truth)):
        (run / f"{name}.geojson").write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    return run


def test_the_true_calibration_moves_the_reports_onto_the_truth_and_zero_changes_nothing(tmp_path: Path) -> None:
    run = _run_dir(tmp_path)
    right, none = tmp_path / "right.json", tmp_path / "none.json"
    right.write_text(json.dumps(dict(zip(PARAM_NAMES, (*MISALIGNMENT, 0.0), strict=True))))
    none.write_text(json.dumps(dict.fromkeys(PARAM_NAMES, 0.0)))
    out = tmp_path / "check.json"
    assert main([str(run), str(right), "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    flown, calibrated = doc["metrics_flown"]["reports"], doc["metrics_calibrated"]["reports"]
    assert flown["n"] == calibrated["n"] > 100 and doc["reports_moved"] == flown["n"]
    assert flown["cep50_m"] > 1.0 and calibrated["cep50_m"] < 0.2, (flown, calibrated)
    assert doc["detections_calibrated"]["cep50_m"] < 0.2 < 1.0 < doc["detections_flown"]["cep50_m"]
    assert main([str(run), str(none), "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["metrics_calibrated"]["reports"]["cep50_m"] == doc["metrics_flown"]["reports"]["cep50_m"]
