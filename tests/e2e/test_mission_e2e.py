"""The whole SITL mission end to end: hub, autopilot stub, synthetic cameras, payload service, ground tool.

Real parts over real UDP on 127.0.0.1 (:func:`sitl.faults.fly_with_faults`, composed like
:func:`sitl.mission.fly`) with the shipped SITL detector. Positions are checked for plumbing
(inside the area the camera can see) and, where a report meets a true vehicle, for accuracy.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from pathlib import Path

import pymap3d
import pytest

from payload_app.report.store import read_rows
from sitl.faults import FaultRun, fly_with_faults, short_mission_options

FOOTPRINT_RADIUS_M = 300.0
"""A measured position lies this close to the flown path: at 100 m AGL the camera (60 deg FOV,
20 deg ahead of nadir, banking up to ~25 deg) sees ground within ~200 m of the vehicle."""
COAST_RADIUS_M = FOOTPRINT_RADIUS_M + 15.0 * 45.0
"""A coasting track is extrapolated for up to ``tracker.coast_timeout_s`` (15 s); two false
boxes can give it a car-like speed (up to ~45 m/s allowed here)."""
MATCHED_CEP50_M = 4.0
"""Reports that meet a true vehicle (within the scorer's 10 m gate) have a median error below this:
a sanity bound for this short plumbing run (25 s of the uncalibrated field scenario, one hit
confirms a track, the best 5 boxes a frame), which gives 2.7-3.2 m; the issue's field target
(CEP50 <= 3 m) is measured on whole flights (BENCHMARKS.md headline: 2.32-2.74 m on four seeds)."""


def _feature_collection(path: Path) -> list[dict]:
    doc = json.loads(path.read_text())
    assert doc["type"] == "FeatureCollection", path
    for f in doc["features"]:
        assert f["type"] == "Feature" and f["geometry"]["type"] == "Point", f
        lon, lat = f["geometry"]["coordinates"][:2]
        assert -90 <= lat <= 90 and -180 <= lon <= 180, f
    return list(doc["features"])


def _distance_to_path_m(lat_deg: float, lon_deg: float, path: list[tuple[float, float, float]]) -> float:
    """Horizontal distance from a point to the nearest sample of the flown path (lat, lon, alt)."""
    best = math.inf
    for lat0, lon0, alt0 in path:
        n, e, _ = pymap3d.geodetic2ned(lat_deg, lon_deg, alt0, lat0, lon0, alt0)
        best = min(best, math.hypot(n, e))
    return best


@pytest.mark.slow
def test_short_mission_reports_reach_the_ground_tool_and_outputs_parse(tmp_path: Path, free_udp_port) -> None:
    t0 = time.monotonic()
    run: FaultRun = asyncio.run(fly_with_faults(short_mission_options(tmp_path, free_udp_port(), 25.0)))
    print(f"mission wall time {time.monotonic() - t0:.1f} s; metrics {run.metrics}")
    assert run.run_error is None

    # reports decoded by the ground tool: tracks with ids and positions near the flown path
    gcs = run.handles.gcs
    tracks = [r for r in gcs.reports if r.msg_type == "PAYLOAD_TRACK_REPORT"]
    assert tracks, f"no track reports; received {dict(gcs.message_counts)}"
    assert all(r.track_id is not None and r.track_id > 0 for r in tracks)
    assert len({r.track_id for r in tracks}) >= 2
    flown = [(s.lat_deg, s.lon_deg, s.alt_amsl_m) for s in run.handles.stub.truth[::10]]
    for r in tracks:
        limit_m = COAST_RADIUS_M if r.state in ("coasting", "lost") else FOOTPRINT_RADIUS_M
        d_m = _distance_to_path_m(r.lat_deg, r.lon_deg, flown)
        assert d_m <= limit_m, f"track {r.track_id} ({r.state}) {d_m:.0f} m from the flown path (> {limit_m} m)"
    assert all(math.isfinite(r.h_acc_m) and r.h_acc_m > 0 for r in tracks)

    # outputs exist and parse
    truth = _feature_collection(tmp_path / "truth.geojson")
    reports = _feature_collection(tmp_path / "reports.geojson")
    detections = _feature_collection(tmp_path / "detections.geojson")
    assert detections, "no geolocated detection in detections.geojson"
    for f in detections[::10]:
        lon, lat = f["geometry"]["coordinates"][:2]
        assert _distance_to_path_m(lat, lon, flown) <= FOOTPRINT_RADIUS_M, f
    assert truth, "the cameras saw no vehicle of the world"
    assert len(reports) == len(gcs.reports)
    assert {f["properties"]["msg_type"] for f in reports} >= {"PAYLOAD_TRACK_REPORT"}
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["reports_received"] == len(gcs.reports)
    assert metrics["vehicles_reported"] == len({r.track_id for r in tracks})
    assert metrics["frame_sets"] >= 10
    assert metrics["trigger_to_report_latency_ms"]["median"] > 0
    assert "tracking" in metrics
    matched = metrics["tracking"]["reports"]
    assert matched["n"] >= 5 and matched["cep50_m"] < MATCHED_CEP50_M, matched
    # the in-process cameras stamp the trigger; the field scenario exposes 20 +- 3 ms after it, so
    # the frame-to-pose error (against exposures.jsonl) shows the poses about 20 ms early
    f2p = metrics["frame_to_pose_ms"]
    assert f2p["n"] >= 10 and abs(f2p["camera_clock_part"]["mean_ms"] + 20.0) < 2.5, f2p
    assert -30.0 < f2p["mean_ms"] < -15.0, f2p
    pose = metrics["pose_at_exposure_deg"]  # the field telemetry's attitude errors: under a degree or two
    assert pose["all"]["n"] >= 10 and all(abs(pose["all"][a]["mean"]) < 3.0 for a in ("roll_deg", "pitch_deg",
                                                                                       "yaw_deg")), pose

    # the session DB: every table filled, the manifest closed with the row counts
    session = run.session_db.parent
    counts = {t: len(read_rows(session, t)) for t in ("frame_sets", "detections", "tracks", "reports")}
    assert all(n > 0 for n in counts.values()), counts
    frame_rows = read_rows(session, "frame_sets")
    assert sum(r["lat_deg"] is not None for r in frame_rows) >= len(frame_rows) // 2
    assert {r["track_id"] for r in read_rows(session, "tracks")} >= {r.track_id for r in tracks}
    manifest = json.loads((session / "manifest.json").read_text())
    assert manifest["ended_utc"] is not None
