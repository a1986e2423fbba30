"""A planned mission switches detection: the whole SITL with the payload connected, real UDP, real model.

The ground tool uploads a short plan and starts it like a pilot; the autopilot stub sends the
plan's MAV_CMD_USER_1 and DO_SET_CAM_TRIGG_DIST items to the payload when it reaches them.
Detection must go ACTIVE within 2 s of the first survey waypoint and OFF within 2 s of the last,
track reports must come only from frames taken while it is on, frame sets must be spaced by
distance flown while DO_SET_CAM_TRIGG_DIST is in force, and the flight record must tell mission
commands from ground-station ones.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import pytest

from payload_app.missions.items import MavCmd, MavFrame, MissionItem
from payload_app.missions.plan_file import plan_of_items, write_plan
from payload_app.report.store import read_rows
from sitl.autopilot.truth_log import read_truth_jsonl
from sitl.faults import short_mission_options
from sitl.mission import MissionParts, fly
from sitl.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]
SWITCH_MAX_S = 2.0
TRIGGER_DISTANCE_M = 12.0
START_AT_SIM_S = 6.5  # the pilot holds the start until then (the payload is up ~2 s into sim time); half a
# second off the autopilot's 1 Hz heartbeat, which a mission client attached only after the hold waited for
# upload (~0.1 s for this plan), arm and start: under 0.45 s on the usual CI machine, 1.3 s on one 5x
# slower (2026-12-24); the bound only catches a start that waits for a slow retry or never comes
TAKE_OFF_AFTER_START_MAX_S = 2.0


def _plan(tmp_path: Path) -> tuple[Path, int, int]:
    """Take-off, a 3-waypoint survey leg with detection and distance triggering, hold; (path, first, last seq)."""
    o = load_scenario(REPO / "config" / "scenarios" / "demo.toml").origin

    def wp(n: float, e: float) -> MissionItem:
        lat, lon, _ = pymap3d.ned2geodetic(n, e, 0.0, o.lat_deg, o.lon_deg, o.alt_amsl_m)
        return MissionItem(0, MavCmd.NAV_WAYPOINT, frame=MavFrame.GLOBAL_RELATIVE_ALT, x=round(float(lat) * 1e7),
                           y=round(float(lon) * 1e7), z=100.0)

    def do(command: int, p1: float, p3: float = 0.0) -> MissionItem:
        return MissionItem(0, command, frame=MavFrame.MISSION, param1=p1, param3=p3)

    items = [MissionItem(0, MavCmd.NAV_TAKEOFF, frame=MavFrame.GLOBAL_RELATIVE_ALT, z=90.0), wp(30.0, 40.0),
             do(MavCmd.USER_1, 1), do(MavCmd.DO_SET_CAM_TRIGG_DIST, TRIGGER_DISTANCE_M, 1), wp(90.0, 50.0),
             wp(150.0, 60.0), do(MavCmd.USER_1, 0), do(MavCmd.DO_SET_CAM_TRIGG_DIST, 0.0), wp(160.0, 60.0)]
    path = tmp_path / "short.plan"
    write_plan(path, plan_of_items([it.renumbered(i) for i, it in enumerate(items)],
                                   home=(o.lat_deg, o.lon_deg, o.alt_amsl_m)))
    return path, 2, 6  # ArduPilot numbering: home is item 0


@pytest.mark.slow
def test_plan_switches_detection_on_and_off_at_its_waypoints(tmp_path: Path, free_udp_port: Any) -> None:
    plan, first_seq, last_seq = _plan(tmp_path)
    opts = short_mission_options(tmp_path / "out", free_udp_port(), 45.0)
    opts = dataclasses.replace(opts, mission_path=plan, start_at_sim_s=START_AT_SIM_S)
    active: list[tuple[float, bool]] = []

    async def watch(parts: MissionParts) -> None:
        state = False
        while True:
            now = parts.service.detector.detection_active()
            if now != state:
                active.append((time.time(), now))
                state = now
            await asyncio.sleep(0.02)

    t0 = time.monotonic()
    result = asyncio.run(fly(opts, script=watch))
    print(f"wall {time.monotonic() - t0:.0f} s; mission {result.metrics['mission']}; "
          f"detection {result.metrics['detection']}")
    assert not result.errors, result.errors
    mission = result.metrics["mission"]
    assert {first_seq, last_seq} <= set(mission["items_reached"]), mission
    _held_until_the_start(result.metrics["start"], result.parts.opts.out_dir / "autopilot_truth.jsonl")

    session = result.session_db.parent
    events = read_rows(session, "mission_events")
    reached = {e["seq"]: e["t_unix_s"] for e in events if e["kind"] == "item_reached"}
    on_at = next(t for t, on in active if on)
    off_at = next(t for t, on in active if not on and t > on_at)
    assert 0 <= on_at - reached[first_seq] < SWITCH_MAX_S, (on_at - reached[first_seq], active)
    assert 0 <= off_at - reached[last_seq] < SWITCH_MAX_S, (off_at - reached[last_seq], active)

    commands = [e for e in events if e["kind"] == "command"]
    user_1 = [e for e in commands if e["command"] == MavCmd.USER_1]
    assert [json.loads(e["params"])[0] for e in user_1] == [1, 0]
    assert {(e["source"], e["source_system"], e["source_component"]) for e in user_1} == {("mission", 1, 1)}
    assert any(e["command"] == MavCmd.DO_SET_CAM_TRIGG_DIST and e["result"] == 0 for e in commands)
    assert result.metrics["detection"][0]["on_by"] == "mission"
    assert all(c["ack_ms"] is not None and c["result"] == 0 for c in mission["payload_commands"])

    tracks = [r for r in result.parts.gcs.reports if r.msg_type == "PAYLOAD_TRACK_REPORT"]
    assert tracks, "no track report while detection was on"
    # the frame set behind each report (its UTC time, to the report's microsecond) was taken between the
    # payload's receipt of the two USER_1 commands, on the payload's own clock: not a watcher's poll
    on_ns, off_ns = (e["t_mono_ns"] for e in user_1)
    taken = [(f["t_unix_s"], f["t_mono_ns"]) for f in read_rows(session, "frame_sets") if f["t_unix_s"] is not None]
    for r in tracks:
        t_unix_s, t_ns = min(taken, key=lambda f: abs(f[0] - r.t_unix_s))
        assert abs(t_unix_s - r.t_unix_s) < 1e-3, f"report of track {r.track_id} at {r.t_unix_s} has no frame set"
        assert on_ns - 0.05e9 <= t_ns <= off_ns, ((t_ns - on_ns) / 1e9, (off_ns - on_ns) / 1e9)

    # while DO_SET_CAM_TRIGG_DIST is in force frame sets are taken every TRIGGER_DISTANCE_M flown
    frames = [f for f in read_rows(session, "frame_sets")
              if f["lat_deg"] is not None and on_at + 1.0 <= f["t_unix_s"] <= off_at - 1.0]
    assert len(frames) >= 3
    ned = np.array([pymap3d.geodetic2ned(f["lat_deg"], f["lon_deg"], 0.0, frames[0]["lat_deg"],
                                         frames[0]["lon_deg"], 0.0)[:2] for f in frames])
    gaps_m = np.linalg.norm(np.diff(ned, axis=0), axis=1)
    assert np.median(gaps_m) >= TRIGGER_DISTANCE_M - 1.0, gaps_m


def _held_until_the_start(start: dict[str, Any], truth_path: Path) -> None:
    """The vehicle stayed where it was until the pilot started the plan at ``start["at_sim_s"]``
    (the requested sim time, or later when the payload came up after it) and flew off after."""
    at_s = start["at_sim_s"]
    assert start["requested_sim_s"] == START_AT_SIM_S and at_s >= START_AT_SIM_S, start
    truth = read_truth_jsonl(truth_path)
    before = [s.pos_ned_m for s in truth if s.t_s < at_s - 0.2]
    after = next(s.pos_ned_m for s in truth if s.t_s >= at_s + 5.0)
    assert len(before) > 100 and np.ptp(np.array(before), axis=0).max() < 1e-6, start
    moving_from_s = next(s.t_s for s in truth if np.abs(np.subtract(s.pos_ned_m, before[0])).max() > 1e-6)
    assert moving_from_s - at_s < TAKE_OFF_AFTER_START_MAX_S, (moving_from_s, start)  # as a deployed flight does
    assert np.linalg.norm(np.subtract(after, before[0])) > 1.0, (after, before[0])  # climbing (85 -> 90 m) or on
