"""``sitl run --post-flight-calibration``'s step after landing (:mod:`sitl.post_flight`) on a flight
whose camera is misaligned by a known amount: the calibration finds it from the record alone, and
the reprocessed reports, scored against truth the way the live ones are, sit on the vehicles."""

from __future__ import annotations

import json
import re
import sqlite3
from pathlib import Path

import numpy as np

from payload_app.geo.frames import ned_to_geodetic
from sitl.post_flight import post_flight_calibration, summary_lines
from tests.geo.boresight_record import ORIGIN, parked_ne_m, sitl_like_geo, write_record
from tests.service.test_reprocess import write_manifest

TRUE = (0.6, -0.8, 0.7, 40.0)  # roll, pitch, yaw deg; latency ms


def _write_truth(run_dir: Path, session: Path) -> None:
    """Every parked vehicle at every frame time (visible: its parking place is near the flown legs)."""
    with sqlite3.connect(session / "record.sqlite") as db:
        times = [t for (t,) in db.execute("SELECT t_unix_s FROM frame_sets ORDER BY t_unix_s")]
    features = []
    for k, (n, e) in enumerate(parked_ne_m()):
        lat, lon, alt = ned_to_geodetic(np.array([n, e, 0.0]), ORIGIN)
        features += [{"type": "Feature", "geometry": {"type": "Point", "coordinates": [float(lon), float(lat),
                                                                                       float(alt)]},
                      "properties": {"vehicle_id": k, "t_unix_s": t, "visible": True}} for t in times]
    (run_dir / "truth.geojson").write_text(json.dumps({"type": "FeatureCollection", "features": features}))


def test_post_flight_calibration_finds_the_misalignment_and_puts_the_reports_on_the_vehicles(tmp_path: Path) -> None:
    session = tmp_path / "state" / "sessions" / "flight"
    write_record(session, sitl_like_geo(), TRUE[:3], TRUE[3], detections=True, pixel_noise_px=0.5)
    write_manifest(session)
    _write_truth(tmp_path, session)
    post = post_flight_calibration(tmp_path, session)
    print(json.dumps({k: v for k, v in post.items() if k != "tracking"}, indent=1))
    for name, true in zip(("boresight_roll_deg", "boresight_pitch_deg", "boresight_yaw_deg"), TRUE, strict=False):
        p = post["boresight"][name]
        assert p["status"] == "estimated" and abs(p["value"] - true) < max(3 * p["sigma"], 0.05), (name, p)
    reports = post["tracking"]["reports"]
    assert reports["n"] > 100 and reports["cep50_m"] < 0.5 and reports["precision_5m"] > 0.95, reports
    out = Path(post["dir"])
    for name in ("boresight.json", "reports.geojson", "reprocess.json", "metrics_track.json", "truth.geojson"):
        assert (out / name).stat().st_size > 0, name
    text = summary_lines(post)
    assert re.search(r"post-flight calibration  roll \+0\.\d\d±0\.\d\d deg, pitch -0\.\d\d±", text), text
    assert re.search(r"latency \+\d+±\d+ ms\n  reprocessed reports      CEP50 0\.\d\d m", text), text


def test_too_little_to_calibrate_is_said_not_reprocessed(tmp_path: Path) -> None:
    session = tmp_path / "state" / "sessions" / "flight"
    legs = (((0.0, -200.0), 90.0, 8.0),)  # one leg: a few vehicles, all from one heading
    write_record(session, sitl_like_geo(), TRUE[:3], TRUE[3], detections=True, legs=legs, n_parked=3)
    write_manifest(session)
    post = post_flight_calibration(tmp_path, session)
    assert "refused" in post, post
    assert "post-flight calibration  none:" in summary_lines(post)
    assert not (tmp_path / "post_flight" / "reports.geojson").exists()
