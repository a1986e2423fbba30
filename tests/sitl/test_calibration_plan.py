"""The boresight calibration flight (config/missions/calibration.plan) and the SITL camera it calibrates."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pymap3d

from payload_app.geo.settings import GeoSettings
from payload_app.missions.items import MavCmd
from payload_app.missions.plan_file import parse_plan, read_plan
from sitl.autopilot.plan_flight import FlightSettings, compile_plan
from sitl.calibration_plan import FAST_M_S, ORBIT_M_S, SLOW_M_S, calibration_plan, main, parked_lot_centre_ne_m
from sitl.mission import hardware_geo, scenario_world
from sitl.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]
FIELD = REPO / "config" / "scenarios" / "field.toml"


def test_shipped_plan_is_the_field_worlds_calibration_flight_over_a_parked_lot() -> None:
    scenario = load_scenario(FIELD)
    plan_path = REPO / "config" / "missions" / "calibration.plan"
    regenerated = calibration_plan(scenario)
    assert json.loads(plan_path.read_text()) == regenerated, "regenerate: python -m sitl.calibration_plan"
    n, e, count = parked_lot_centre_ne_m(scenario)
    assert count >= 10
    parked = np.array([(p.north_m, p.east_m) for p in scenario_world(scenario).parked.values()])
    assert (np.hypot(parked[:, 0] - n, parked[:, 1] - e) <= 40.0).sum() >= 10  # the lot is really there


def test_the_plan_flies_opposite_headings_two_speeds_and_a_full_orbit(tmp_path: Path) -> None:
    scenario = load_scenario(FIELD)
    out = tmp_path / "cal.plan"
    assert main([str(FIELD), str(out), "--centre", "20", "-100"]) == 0
    plan = parse_plan(out.read_text(), out)
    items = plan.items
    commands = [it.command for it in items]
    assert commands[0] == MavCmd.NAV_TAKEOFF and commands[-1] == MavCmd.NAV_RETURN_TO_LAUNCH
    speeds = [it.param2 for it in items if it.command == MavCmd.DO_CHANGE_SPEED]
    assert {SLOW_M_S, FAST_M_S, ORBIT_M_S} <= set(speeds)
    on = [i for i, it in enumerate(items) if it.command == MavCmd.USER_1 and it.param1 == 1]
    off = [i for i, it in enumerate(items) if it.command == MavCmd.USER_1 and it.param1 == 0]
    assert len(on) == 1 and len(off) == 1 and on[0] < off[0]
    o = scenario.origin
    wps = [(i, it) for i, it in enumerate(items) if it.command == MavCmd.NAV_WAYPOINT]
    ne = np.array([pymap3d.geodetic2ned(it.lat_deg, it.lon_deg, o.alt_amsl_m, o.lat_deg, o.lon_deg, o.alt_amsl_m)[:2]
                   for _, it in wps])
    courses = np.degrees(np.arctan2(np.diff(ne[:, 1]), np.diff(ne[:, 0]))) % 360.0
    legs = np.hypot(*np.diff(ne, axis=0).T)
    straight = {round(float(c)) % 360 for c, d in zip(courses, legs, strict=True) if d > 100.0}
    assert {0, 180, 90, 270} <= straight, straight  # north, south, east, west passes over the lot
    orbit = np.hypot(ne[:, 0] - 20.0, ne[:, 1] + 100.0)
    on_circle = np.flatnonzero(np.abs(orbit - 25.0) < 0.5)
    turned = np.unwrap(np.radians(courses[on_circle[0]:on_circle[-1]]))
    assert abs(np.degrees(turned[-1] - turned[0])) >= 300.0  # a whole orbit, flown without stopping
    # The stub flies all of it, detection on before the first pass and off after the orbit.
    flight = compile_plan(read_plan(out).items, 0, o, np.array([0.0, 0.0, -85.0]), 0.0,
                          FlightSettings.of(scenario.mission))
    actions = [(ev.t_s, ev.item.param1) for ev in flight.events if ev.kind == "action" and
               ev.item.command == MavCmd.USER_1]
    assert [p for _, p in actions] == [1.0, 0.0] and 120.0 < actions[1][0] - actions[0][0] < 170.0


def test_the_simulated_camera_does_not_move_with_the_payloads_calibration(tmp_path: Path) -> None:
    """A calibration given to the payload (geo.boresight_file) must not rotate the SITL's true camera."""
    cal = tmp_path / "b.json"
    cal.write_text(json.dumps({"boresight_roll_deg": 0.9, "boresight_pitch_deg": -1.2, "boresight_yaw_deg": 0.9,
                               "exposure_latency_ms": 140.0}))
    geo = GeoSettings(hfov_deg=40.0, mount_pitch_deg=-70.0, boresight_file=cal)
    assert geo.boresight_pitch_deg == -1.2
    hw = hardware_geo(geo)
    assert (hw.boresight_roll_deg, hw.boresight_pitch_deg, hw.boresight_yaw_deg, hw.exposure_latency_ms) == (0, 0, 0, 0)
    assert hw.boresight_file is None and hw.mount_pitch_deg == -70.0 and hw.hfov_deg == 40.0
    assert hardware_geo(GeoSettings(hfov_deg=40.0, mount_pitch_deg=-70.0)) == hw
