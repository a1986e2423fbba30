"""The scripted ``[mission]`` survey of a scenario as a QGroundControl plan (``config/missions/*.plan``).

The survey's lanes and its half-circle turns (one waypoint every ``TURN_STEP_DEG``) become the
generated items of a QGroundControl survey ComplexItem, after a NAV_TAKEOFF to the survey
altitude and before a NAV_RETURN_TO_LAUNCH. Detection is switched on (MAV_CMD_USER_1 param1 1) at
the first survey waypoint and off (param1 0) after the last; the survey flies at its ground speed
(DO_CHANGE_SPEED), the rest at the scenario's transit speed. ``python -m sitl.survey_plan
SCENARIO OUT.plan`` writes it; ``config/missions/demo.plan`` is this of ``config/scenarios/demo.toml``.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d

from payload_app.missions.items import MavCmd, MavFrame, MissionItem
from payload_app.missions.plan_file import plan_json, simple_item_json, survey_item_json, write_plan
from sitl.autopilot.mission_plan import TURN_POINTS, lawnmower_ned_m
from sitl.scenario import Scenario, load_scenario

TURN_STEP_DEG = 30.0
"""Waypoint spacing along a lane-end turn (the flight joins them without stopping)."""


def survey_waypoints_ned_m(scenario: Scenario) -> np.ndarray:
    """Lane ends and turn waypoints of the survey, shape (K, 3), local NED about home."""
    poly = lawnmower_ned_m(scenario.mission.survey)
    step = round(TURN_STEP_DEG / (180.0 / (TURN_POINTS - 1)))
    keep: list[int] = [0, 1]
    i = 2
    while i < len(poly):
        arc = range(i, i + TURN_POINTS - 2)
        keep += [k for j, k in enumerate(arc, start=1) if j % step == 0]
        keep += [i + TURN_POINTS - 2, i + TURN_POINTS - 1]  # next lane's start and end
        i += TURN_POINTS
    return poly[keep]


def survey_plan(scenario: Scenario) -> dict[str, Any]:
    """The plan document (see the module doc)."""
    o, mission, survey = scenario.origin, scenario.mission, scenario.mission.survey
    rel = MavFrame.GLOBAL_RELATIVE_ALT

    def position(n: float, e: float) -> tuple[int, int]:
        lat, lon, _ = pymap3d.ned2geodetic(n, e, 0.0, o.lat_deg, o.lon_deg, o.alt_amsl_m)
        return round(float(lat) * 1e7), round(float(lon) * 1e7)

    def waypoint(n: float, e: float) -> MissionItem:
        x, y = position(n, e)
        return MissionItem(0, MavCmd.NAV_WAYPOINT, frame=rel, x=x, y=y, z=survey.alt_agl_m)

    def do(command: int, *params: float) -> MissionItem:
        p = [*params, 0.0, 0.0, 0.0, 0.0][:4]
        return MissionItem(0, command, frame=MavFrame.MISSION, param1=p[0], param2=p[1], param3=p[2], param4=p[3])

    points = survey_waypoints_ned_m(scenario)
    survey_items = [waypoint(*points[0, :2]), do(MavCmd.DO_CHANGE_SPEED, 1, survey.ground_speed_m_s, -1),
                    do(MavCmd.USER_1, 1), *(waypoint(n, e) for n, e, _ in points[1:]), do(MavCmd.USER_1, 0),
                    do(MavCmd.DO_CHANGE_SPEED, 1, mission.transit_speed_m_s, -1)]
    hx, hy = position(0.0, 0.0)
    takeoff = MissionItem(0, MavCmd.NAV_TAKEOFF, frame=rel, x=hx, y=hy, z=survey.alt_agl_m)
    heading = math.radians(survey.heading_deg)
    along = np.array([math.cos(heading), math.sin(heading)])
    right = np.array([-math.sin(heading), math.cos(heading)])
    centre = np.array([survey.centre_north_m, survey.centre_east_m])
    corners = [centre + a * survey.length_m / 2 * along + b * survey.width_m / 2 * right
               for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    polygon = [(x / 1e7, y / 1e7) for x, y in (position(float(c[0]), float(c[1])) for c in corners)]
    entries = [simple_item_json(takeoff, 1),
               survey_item_json(survey_items, 2, polygon_deg=polygon, angle_deg=survey.heading_deg,
                                spacing_m=survey.lane_spacing_m, alt_m=survey.alt_agl_m),
               simple_item_json(MissionItem(0, MavCmd.NAV_RETURN_TO_LAUNCH, frame=MavFrame.MISSION),
                                2 + len(survey_items))]
    return plan_json(entries, home=(o.lat_deg, o.lon_deg, o.alt_amsl_m), cruise_speed_m_s=mission.transit_speed_m_s,
                     hover_speed_m_s=mission.transit_speed_m_s)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="write a scenario's scripted survey as a QGroundControl plan")
    p.add_argument("scenario", type=Path)
    p.add_argument("out", type=Path)
    args = p.parse_args(argv)
    write_plan(args.out, survey_plan(load_scenario(args.scenario)))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
