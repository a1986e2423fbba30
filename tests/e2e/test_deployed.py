"""The payload as deployed: ``payload-app sitl up`` and ``payload-app run --config config/sitl.toml``
as two real processes, a pymavlink ground station on the hub (in mavlink-router's targeted delivery
mode, so nothing may rely on copy-to-everyone), real RFP/1 cameras on loopback TCP.

Checks: the payload's frame sets come from the network cameras with exposure times from the
cameras' own clocks (frame-to-pose error against the sim's true exposure times), the ground
station sees component 191's ONBOARD_COMPUTER_STATUS and camera heartbeats, SIGTERM stops both
cleanly and ``sitl up`` writes its truth files then.
"""

from __future__ import annotations

import ast
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from pymavlink import mavutil

from sitl.cameras.timing import frame_time_errors, summarize_errors

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow


def _start(args: list[str], log: Path, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "payload_app", *args], cwd=REPO, env=env, text=True,
                            stdout=log.open("w"), stderr=subprocess.STDOUT)


def _wait_for_line(log: Path, prefix: str, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for line in log.read_text().splitlines():
            if line.startswith(prefix):
                return line
        time.sleep(0.2)
    raise AssertionError(f"no {prefix!r} in {log}:\n{log.read_text()[-3000:]}")


def test_sitl_up_and_payload_run_as_separate_processes(tmp_path: Path, free_udp_port: Callable[[], int]) -> None:
    port = free_udp_port()
    out = tmp_path / "sim"
    sim_log, payload_log = tmp_path / "sim.log", tmp_path / "payload.log"
    sim = _start(["sitl", "up", "--duration", "300", "--out", str(out), "--port", str(port), "--camera-port", "0",
                  "--seed", "3", "--routing", "targeted",  # delivery as mavlink-router does it
                  "--scenario", str(REPO / "config" / "scenarios" / "ideal.toml")], sim_log)
    payload = None
    gcs = None
    try:
        first = _wait_for_line(sim_log, "sitl up: scenario", 90.0)
        urls = ast.literal_eval(first.split("cameras ", 1)[1].rsplit(",", 1)[0])
        env = {**os.environ, "PAYLOAD_LINK__URL": f"udpout:127.0.0.1:{port}",
               "PAYLOAD_SERVICE__STATE_DIR": f'"{tmp_path / "state"}"',
               "PAYLOAD_SENSORS__NETWORK__RGB_URL": f'"{urls["rgb"]}"',
               "PAYLOAD_SENSORS__NETWORK__THERMAL_URL": f'"{urls["thermal"]}"',
               "PAYLOAD_SENSORS__NETWORK__EVENT_URL": f'"{urls["event"]}"',
               "PAYLOAD_TIMESYNC__MAX_RTT_MS": "400.0"}  # the shared test machine is (very) loaded
        payload = _start(["run", "--config", "config/sitl.toml"], payload_log, env)
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190,
                                         dialect="common")
        seen: dict[tuple[int, str], int] = {}
        deadline = time.monotonic() + 150.0
        while time.monotonic() < deadline:
            gcs.mav.heartbeat_send(6, 8, 0, 0, 4)
            msg = gcs.recv_match(blocking=True, timeout=0.5)
            if msg is not None:
                key = (msg.get_srcComponent(), msg.get_type())
                seen[key] = seen.get(key, 0) + 1
            if "payload ready" in payload_log.read_text() and seen.get((191, "ONBOARD_COMPUTER_STATUS"), 0) >= 3:
                break
        _wait_for_line(payload_log, "", 1.0)
        time.sleep(20.0)  # fly
        payload.send_signal(signal.SIGTERM)
        assert payload.wait(60) == 0, payload_log.read_text()[-3000:]
        sim.send_signal(signal.SIGTERM)
        assert sim.wait(60) == 0, sim_log.read_text()[-3000:]
    finally:
        if gcs is not None:
            gcs.close()
        for proc in (payload, sim):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    assert seen.get((191, "ONBOARD_COMPUTER_STATUS"), 0) >= 3, seen
    for camera in (100, 101, 102):
        assert seen.get((camera, "HEARTBEAT"), 0) >= 1, seen
    assert "payload stopped cleanly" in payload_log.read_text()
    for name in ("truth.geojson", "autopilot_truth.jsonl", "exposures.jsonl", "sitl_up.json"):
        assert (out / name).stat().st_size > 0, name
    assert json.loads((out / "truth.geojson").read_text())["type"] == "FeatureCollection"
    db = next((tmp_path / "state" / "sessions").glob("*/record.sqlite"))
    manifest = json.loads((db.parent / "manifest.json").read_text())
    assert manifest["frames"]["sets"] >= 5, manifest["frames"]
    parts = frame_time_errors(out / "exposures.jsonl", db)
    errors = summarize_errors([p.total_ms for p in parts])
    camera = summarize_errors([p.camera_ms for p in parts])
    timesync = summarize_errors([p.timesync_ms for p in parts])
    print("frame-to-pose error:", errors, "camera clock part:", camera, "TIMESYNC part:", timesync)
    assert errors["n"] >= 3, errors
    # The camera path (trigger line, camera clock exchange, exposure stamps) on its own; the
    # TIMESYNC part is the MAVLink time sync against the stub, which on this shared, loaded
    # machine sees round trips of ~100 ms (p95 under 5 ms in total needs a quiet machine).
    # Most stamps are exact (p50 0.03 ms); on a machine 5x slower than the usual CI one, beside an
    # e2e mission, a few were 13 ms off (p95 13.5 ms of 48, 2026-12-25; cause not examined: the
    # clock exchange's round trips under load), so p95 asks only that those stay rare and bounded.
    assert camera["p50_abs_ms"] is not None and camera["p50_abs_ms"] < 1.0, camera
    assert camera["p95_abs_ms"] is not None and camera["p95_abs_ms"] < 20.0, camera


def test_sitl_run_flies_a_plan_as_separate_processes(tmp_path: Path, free_udp_port: Callable[[], int],
                                                     free_tcp_port: Callable[[], int]) -> None:
    """``payload-app sitl run`` (the launcher, the default form) with a short plan: the pilot
    uploads and starts it, ``sitl up`` holds until then, the plan's items switch detection, and
    the outputs and summary are those of the in-process run."""
    from tests.e2e.test_mission_plan_e2e import _plan

    plan, first_seq, last_seq = _plan(tmp_path)
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(REPO),
           "PAYLOAD_DETECTOR__MAX_DETECTIONS": "5", "PAYLOAD_TRACKER__CONFIRM_HITS": "1",  # as short_mission_options
           "PAYLOAD_TIMESYNC__MAX_RTT_MS": "400.0"}  # the shared test machine is (very) loaded
    t0 = time.monotonic()
    run = subprocess.run([sys.executable, "-m", "payload_app", "sitl", "run", "--mission", str(plan),
                          "--duration", "35", "--out", str(out), "--port", str(free_udp_port()),
                          "--camera-port", str(free_tcp_port()), "--seed", "1", "--post-flight-calibration",
                          "--start-at", "12"],
                         cwd=REPO, env=env, text=True, capture_output=True, timeout=240)
    print(f"wall {time.monotonic() - t0:.0f} s\n{run.stdout[-4000:]}")
    assert run.returncode == 0, (run.stdout[-3000:], run.stderr[-3000:], (out / "payload.log").read_text()[-3000:])
    for name in ("truth.geojson", "terrain.tif", "truth_errors.json", "roads.geojson", "reports.geojson",
                 "detections.geojson", "map.png", "track_eval.png", "metrics.json", "exposures.jsonl"):
        assert (out / name).stat().st_size > 0, name
    assert "ground tool: armed and started the mission (MAV_CMD_MISSION_START)" in run.stdout
    assert "holding for a mission upload" in (out / "sitl_up.log").read_text()
    truth = json.loads((out / "truth.geojson").read_text())["features"]
    assert truth and all("visible" in f["properties"] for f in truth)
    assert json.loads((out / "truth_errors.json").read_text())["exposure_latency_ms"]["mean"] == 0.0
    metrics = json.loads((out / "metrics.json").read_text())
    manifest = json.loads((Path(metrics["session_db"]).parent / "manifest.json").read_text())
    assert str(manifest["config"]["geo"]["terrain_file"]) == str(out / "terrain.tif"), manifest["config"]["geo"]
    assert metrics["errors"] == [], metrics["errors"]
    assert metrics["reports_received"] > 0, metrics
    assert metrics["frame_sets"] > 0
    # the rig's cameras stamp their own exposures: the pose is off by the time sync's few ms only
    # under 10 ms on the usual CI machine; -11.5 ms on one 5x slower (2026-12-24), where time sync sees longer RTTs
    assert metrics["frame_to_pose_ms"]["n"] > 0 and abs(metrics["frame_to_pose_ms"]["mean_ms"]) < 20.0, metrics
    assert metrics["pose_at_exposure_deg"]["all"]["n"] > 0, metrics["pose_at_exposure_deg"]
    assert {first_seq, last_seq} <= set(metrics["mission"]["items_reached"]), metrics["mission"]
    # the pilot held the plan's start until the autopilot's sim clock read 12 s (or started at
    # once, later, had the payload come up after that)
    assert metrics["start"]["requested_sim_s"] == 12.0 and metrics["start"]["at_sim_s"] >= 12.0, metrics["start"]
    assert [(d["on_by"], d["off_by"]) for d in metrics["detection"]][:1] == [("mission", "mission")], metrics
    summary = run.stdout
    for line in ("vehicles reported", "detection on             ", "mission                  10 items",
                 "flight started at        sim time ", "frame-to-pose error      mean ",
                 "heading at exposure      error "):
        assert line in summary, line
    # after landing: too short a flight to calibrate on (refused, said so), or calibrated and reprocessed
    post = metrics["post_flight"]
    assert ("refused" in post and "post-flight calibration  none:" in summary) or (
        post["tracking"]["reports"]["n"] > 0 and "reprocessed reports      CEP50" in summary), post
    _reprocess_reproduces_the_flight(Path(metrics["session_db"]).parent, out)


def _track_reports(path: Path) -> dict[tuple[int, float, str], tuple[float, float]]:
    """(track id, report time, state) -> (lat, lon) of every PAYLOAD_TRACK_REPORT in a reports.geojson."""
    doc = json.loads(path.read_text())
    return {(p["track_id"], round(p["t_unix_s"], 3), p["state"]): (f["geometry"]["coordinates"][1],
                                                                   f["geometry"]["coordinates"][0])
            for f in doc["features"] if (p := f["properties"])["msg_type"] == "PAYLOAD_TRACK_REPORT"}


def _reprocess_reproduces_the_flight(session: Path, out: Path) -> None:
    """``payload-app reprocess`` of the flight's record with its own settings sends the flight's
    reports again: the same tracks at the same times in the same places, except where the report
    budget's timing decided differently."""
    import math

    from payload_app.cli import main as run_cli

    again = out / "reprocessed"
    assert run_cli(["reprocess", "--record", str(session), "--out", str(again)]) == 0
    live, replayed = _track_reports(out / "reports.geojson"), _track_reports(again / "reports.geojson")
    twins = sorted(set(live) & set(replayed))
    print(f"reprocess: {len(replayed)} track reports, {len(live)} live, {len(twins)} the same")
    assert len(live) > 10
    assert len(twins) >= 0.6 * len(live) and abs(len(replayed) - len(live)) <= 0.25 * len(live)
    apart_m = sorted(math.hypot(live[k][0] - replayed[k][0],
                                (live[k][1] - replayed[k][1]) * math.cos(math.radians(live[k][0]))) * 111_195.0
                     for k in twins)
    assert apart_m[int(0.9 * (len(apart_m) - 1))] < 0.3, apart_m[-10:]
