"""``payload-app reprocess``: a flight record's detections through the production pipeline again.

The record is the synthetic boresight flight (:mod:`tests.geo.boresight_record`): parked vehicles
seen by a camera misaligned against its calibration, the detections recorded as the pipeline
records them. Reprocessed with the flown (nominal) calibration, the reports are off by the
misalignment; with a boresight file of the true values, they sit on the parked vehicles. The
reports go through the real report sink, pymavlink packing and the ground tool's decoding, into
the GeoJSON that ``eval-track`` scores. The fidelity against a real flight (same reports when
nothing changes) is checked in ``tests/e2e/test_deployed.py``.
"""

from __future__ import annotations

import json
import logging
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from payload_app.cli import main as run_cli
from payload_app.geo.frames import GeoOrigin, geodetic_to_ned
from payload_app.report.mission_log import USER_1
from payload_app.service.reprocess import load_recorded_frames
from payload_app.track.settings import TrackerSettings
from tests.geo.boresight_record import ORIGIN, parked_ne_m, sitl_like_geo, write_record

TRUE = (0.6, -0.8, 0.7, 0.0)  # roll, pitch, yaw deg; latency ms


def write_manifest(session: Path) -> None:
    """What the service writes about its settings: the sections reprocess reads."""
    geo = sitl_like_geo()
    config = {"geo": json.loads(geo.model_dump_json()), "tracker": json.loads(TrackerSettings().model_dump_json()),
              "report": {}, "link": {}}
    (session / "manifest.json").write_text(json.dumps({"config": config}))


@pytest.fixture(scope="module")
def record(tmp_path_factory: pytest.TempPathFactory) -> Path:
    session = tmp_path_factory.mktemp("flight") / "session"
    assert write_record(session, sitl_like_geo(), TRUE[:3], TRUE[3], detections=True) > 500
    write_manifest(session)
    return session


def _report_errors_m(out: Path, origin: GeoOrigin = ORIGIN) -> np.ndarray:
    """Distance of every observed (new / updated) track report to the nearest parked vehicle (m)."""
    doc = json.loads((out / "reports.geojson").read_text())
    parked = parked_ne_m()
    errors = []
    for f in doc["features"]:
        p = f["properties"]
        if p["msg_type"] != "PAYLOAD_TRACK_REPORT" or p["state"] not in ("new", "updated"):
            continue
        lon, lat, alt = f["geometry"]["coordinates"]
        ne = geodetic_to_ned(lat, lon, alt, origin)[:2]
        errors.append(float(np.min(np.hypot(*(parked - ne).T))))
    return np.array(errors)


def test_a_boresight_file_moves_the_reprocessed_reports_onto_the_vehicles(record: Path, tmp_path: Path) -> None:
    flown, calibrated = tmp_path / "flown", tmp_path / "calibrated"
    boresight = tmp_path / "boresight.json"
    boresight.write_text(json.dumps(dict(zip(("boresight_roll_deg", "boresight_pitch_deg", "boresight_yaw_deg",
                                              "exposure_latency_ms"), TRUE, strict=True))))
    assert run_cli(["reprocess", "--record", str(record), "--out", str(flown)]) == 0
    assert run_cli(["reprocess", "--record", str(record), "--out", str(calibrated), "--boresight", str(boresight)]) == 0
    before, after = _report_errors_m(flown), _report_errors_m(calibrated)
    assert len(before) > 50 and len(after) > 50
    print(f"median error flown {np.median(before):.2f} m, calibrated {np.median(after):.2f} m")
    assert np.median(before) > 1.0  # 1 deg at ~100 m range
    assert np.median(after) < 0.4 < np.median(before) / 3
    summary = json.loads((calibrated / "reprocess.json").read_text())
    assert summary["applied"]["boresight_pitch_deg"] == pytest.approx(TRUE[1])
    assert summary["flown"]["boresight_pitch_deg"] == 0.0
    # no switch recorded: detection on throughout, from the first to the last frame set with a detection
    frames = load_recorded_frames(record)
    seen = [k for k, f in enumerate(frames) if f.detections]
    assert [f.processed for f in frames] == [seen[0] <= k <= seen[-1] for k in range(len(frames))]
    assert summary["processed"] == seen[-1] - seen[0] + 1 > 0.9 * summary["frame_sets"]
    assert summary["detections"] == summary["located"] > 500
    assert summary["track_reports"]["new"] >= 16  # every parked vehicle (some again on a later leg)
    assert summary["messages"]["CAMERA_IMAGE_CAPTURED"] == summary["frame_sets"]


def test_only_frame_sets_inside_a_detection_interval_are_processed(record: Path, tmp_path: Path,
                                                                   caplog: pytest.LogCaptureFixture) -> None:
    """A switch on and off in the record's mission events bounds what the flight ran detection on;
    leaving the interval reports every live track lost once. Detections recorded outside it (here
    the synthetic record has them throughout) are said to be left out."""
    session = tmp_path / "session"
    session.mkdir()
    for name in ("record.sqlite", "manifest.json"):
        (session / name).write_bytes((record / name).read_bytes())
    with sqlite3.connect(session / "record.sqlite") as db:
        (t0,) = db.execute("SELECT min(t_unix_s) FROM frame_sets").fetchone()
        for t, on in ((t0 + 50.0, 1.0), (t0 + 90.0, 0.0)):
            db.execute("INSERT INTO mission_events VALUES (?, ?, 'command', NULL, ?, ?, 255, 190, 'ground station', "
                       "191, 0)", (int(t * 1e9), t, USER_1, json.dumps([on, 0, 0, 0, 0, 0, 0])))
    with caplog.at_level(logging.WARNING, logger="payload_app.service.reprocess"):
        frames = load_recorded_frames(session)
    assert "recorded detections lie outside the detection-on intervals" in caplog.text
    processed = [f.frame_set.t_unix_s - t0 for f in frames if f.processed]
    assert 80 <= len(processed) <= 85  # 40 s at 2 Hz, and up to the 1 s switch tolerance either side
    assert min(processed) >= 49.0 and max(processed) <= 91.0
    out = tmp_path / "out"
    assert run_cli(["reprocess", "--record", str(session), "--out", str(out)]) == 0
    reports = [f["properties"] for f in json.loads((out / "reports.geojson").read_text())["features"]
               if f["properties"]["msg_type"] == "PAYLOAD_TRACK_REPORT"]
    assert reports and all(t0 + 49.0 <= r["t_unix_s"] <= t0 + 91.0 for r in reports)
    lost = [r["track_id"] for r in reports if r["state"] == "lost"]
    assert len(lost) == len(set(lost)) > 0


def test_bad_inputs_exit_2_naming_what_is_wrong(record: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert run_cli(["reprocess", "--record", str(tmp_path / "nowhere"), "--out", str(out)]) == 2
    assert "no such session directory" in capsys.readouterr().err
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "manifest.json").write_bytes((record / "manifest.json").read_bytes())
    (corrupt / "record.sqlite").write_bytes(b"not a database at all" * 100)
    assert run_cli(["reprocess", "--record", str(corrupt), "--out", str(out)]) == 2
    assert "not a readable flight record" in capsys.readouterr().err
    no_manifest = tmp_path / "no_manifest"
    no_manifest.mkdir()
    (no_manifest / "record.sqlite").write_bytes((record / "record.sqlite").read_bytes())
    assert run_cli(["reprocess", "--record", str(no_manifest), "--out", str(out)]) == 2
    assert "give the profile with --config" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text('{"boresight_roll_deg": 1.0}')
    assert run_cli(["reprocess", "--record", str(record), "--out", str(out), "--boresight", str(bad)]) == 2
    assert f"boresight_file {bad}: boresight_pitch_deg" in capsys.readouterr().err
    assert not out.exists()  # nothing written on a refusal
