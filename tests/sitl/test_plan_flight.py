"""The demo plan compiled into the stub's timeline: the same survey, attitude law and wobble as the script."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pymap3d

from payload_app.missions.items import MavCmd
from payload_app.missions.plan_file import read_plan
from sitl.autopilot.plan_flight import FlightSettings, compile_plan
from sitl.autopilot.trajectory import Trajectory
from sitl.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]


def test_demo_plan_flies_the_scripted_survey() -> None:
    scenario = load_scenario(REPO / "config" / "scenarios" / "demo.toml")
    o = scenario.origin
    items = read_plan(REPO / "config" / "missions" / "demo.plan").for_autopilot(3)
    t0 = 3.0
    plan = compile_plan(items, 1, o, np.array([0.0, 0.0, -85.0]), t0, FlightSettings.of(scenario.mission))
    reached = {e.seq: e.t_s for e in plan.events if e.kind == "reached"}
    nav = [it.seq for it in items[1:] if it.is_nav]
    assert list(reached) == nav, "every navigation item is reached, in order"
    assert np.all(np.diff([reached[s] for s in nav]) >= 0)
    actions = [(e.t_s, e.item.command, e.item.param1) for e in plan.events if e.kind == "action"]
    user_1 = [(t, p1) for t, c, p1 in actions if c == MavCmd.USER_1]
    waypoints = [it.seq for it in items if it.command == MavCmd.NAV_WAYPOINT and it.seq > 0]
    assert user_1 == [(reached[waypoints[0]], 1.0), (reached[waypoints[-1]], 0.0)]
    survey = [s for s in plan.segments if s.leg is not None and s.t_start_s >= reached[waypoints[0]] - 2.0
              and s.t_end_s <= reached[waypoints[-1]] + 6.0]
    assert len(survey) == 1, "lanes and turns are one polyline: no stop inside the survey"
    assert survey[0].leg is not None and survey[0].leg.speed_m_s == scenario.mission.survey.ground_speed_m_s

    flown = Trajectory(scenario, 0, segments=plan.segments, armed_interval_s=(-np.inf, plan.touchdown_s))
    scripted = Trajectory(scenario, 0)
    for seq in waypoints:  # the flown path passes through every waypoint (2 m acceptance radius + smoothing)
        it = items[seq]
        n, e, _ = pymap3d.geodetic2ned(it.lat_deg, it.lon_deg, o.alt_amsl_m, o.lat_deg, o.lon_deg, o.alt_amsl_m)
        t = np.arange(reached[seq] - 3.0, reached[seq] + 3.0, 0.05)
        pos = flown.states_at(t).pos_ned_m
        assert np.min(np.hypot(pos[:, 0] - n, pos[:, 1] - e)) < 3.0, seq
        assert np.allclose(-pos[:, 2], 100.0, atol=0.5)
    t_survey = np.arange(reached[waypoints[0]], reached[waypoints[-1]], 0.1)
    bank_plan = np.degrees(np.abs(flown.states_at(t_survey).roll_pitch_yaw_rad[:, 0]))
    phase = scripted.phase_named("survey")
    bank_script = np.degrees(np.abs(scripted.states_at(np.arange(phase.t_start_s, phase.t_end_s, 0.1))
                                    .roll_pitch_yaw_rad[:, 0]))
    assert abs(bank_plan.max() - bank_script.max()) < 6.0, (bank_plan.max(), bank_script.max())
    assert abs(flown.state_at(t0 - 1.0).alt_rel_home_m - 85.0) < 0.1, "holds where it was until the start"
