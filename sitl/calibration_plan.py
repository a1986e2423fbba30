"""A boresight calibration flight as a QGroundControl plan (``config/missions/calibration.plan``).

``payload-app calibrate boresight`` estimates the camera's mount misalignment and exposure latency
from how repeated sightings of the same parked vehicles scatter. On a survey lawnmower flown at
one speed the camera pitch and the latency both shift the ground point along track with the sign
of the heading, so the estimator cannot tell them apart (it then holds the latency at the
profile's value). This plan flies the sightings that separate them, over the densest group of
parked vehicles of the scenario's world (or ``--centre N E``), at the survey altitude:

1. a pass north and a pass south over the lot centre at ``SLOW_M_S`` (opposite headings: a
   sideways or along-track offset fixed to the camera flips sign between them);
2. a pass east and a pass west at ``FAST_M_S`` (the pitch offset is the same at either speed,
   the latency's ``speed x latency`` is not: together with 1. the two separate);
3. a full orbit of ``ORBIT_RADIUS_M`` about the lot at ``ORBIT_M_S`` (a coordinated turn banks
   ``atan(v^2 / (g r))``, about 22 deg: every heading, with the body tilted, which separates a
   heading bias from the camera's own yaw a little).

Passes reverse with a stop-and-turn (the multirotor stops at course changes sharper than 45
deg); the orbit is flown through waypoints every ``ORBIT_STEP_DEG`` without stopping. Detection is
switched on (MAV_CMD_USER_1 param1 1) at the first pass's start and off after the orbit; the
flight ends with NAV_RETURN_TO_LAUNCH. ``python -m sitl.calibration_plan SCENARIO OUT.plan``
writes it; ``config/missions/calibration.plan`` is this of ``config/scenarios/field.toml``.
Fly it with ``payload-app sitl run --mission config/missions/calibration.plan --duration 200``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d

from payload_app.missions.items import MavCmd, MavFrame, MissionItem
from payload_app.missions.plan_file import plan_of_items, write_plan
from sitl.scenario import Scenario, load_scenario

PASS_HALF_LENGTH_M = 70.0
"""Each straight pass runs from this far before the lot centre to this far beyond it."""
SLOW_M_S = 6.0
FAST_M_S = 14.0
ORBIT_M_S = 10.0
ORBIT_RADIUS_M = 25.0
ORBIT_STEP_DEG = 30.0
LOT_RADIUS_M = 40.0
"""Parked vehicles within this distance of one another count as one lot."""
SEARCH_RADIUS_M = 300.0
"""The lot is looked for within this distance of home."""


def parked_lot_centre_ne_m(scenario: Scenario) -> tuple[float, float, int]:
    """(north_m, east_m, count): the mean of the parked vehicles within ``LOT_RADIUS_M`` of the
    parked vehicle with the most such neighbours, among those within ``SEARCH_RADIUS_M`` of home."""
    from sitl.mission import scenario_world

    world = scenario_world(scenario)
    ne = np.array([(p.north_m, p.east_m) for p in world.parked.values()], dtype=float).reshape(-1, 2)
    ne = ne[np.hypot(ne[:, 0], ne[:, 1]) <= SEARCH_RADIUS_M]
    if len(ne) == 0:
        raise ValueError(f"scenario {scenario.name}: no parked vehicle within {SEARCH_RADIUS_M:g} m of home; "
                         "give --centre N E")
    near = np.hypot(*(ne[:, None, :] - ne[None, :, :]).transpose(2, 0, 1)) <= LOT_RADIUS_M
    best = int(np.argmax(near.sum(axis=1)))
    lot = ne[near[best]]
    centre = lot.mean(axis=0)
    return round(float(centre[0]), 1), round(float(centre[1]), 1), len(lot)


def calibration_waypoints(centre_ne_m: tuple[float, float]) -> list[tuple[str, float, np.ndarray]]:
    """The pattern as (phase, speed m/s, (K, 2) north/east waypoints); the first point of each
    phase is where that phase starts."""
    c = np.asarray(centre_ne_m, dtype=float)
    h = PASS_HALF_LENGTH_M
    north, east = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    angles = np.radians(np.arange(0.0, 360.0 + 1e-9, ORBIT_STEP_DEG))
    orbit = c - ORBIT_RADIUS_M * np.column_stack([np.sin(angles), np.cos(angles)])  # from the west, via south
    return [
        ("north, slow", SLOW_M_S, np.array([c - h * north, c + h * north])),
        ("south, slow", SLOW_M_S, np.array([c - h * north])),
        ("east, fast", FAST_M_S, np.array([c - h * east, c + h * east])),
        ("west, fast", FAST_M_S, np.array([c - h * east])),
        ("orbit", ORBIT_M_S, orbit),
    ]


def calibration_plan(scenario: Scenario, centre_ne_m: tuple[float, float] | None = None) -> dict[str, Any]:
    """The plan document (see the module doc); ``centre_ne_m`` None: the densest parked lot."""
    o, mission = scenario.origin, scenario.mission
    alt_m = mission.survey.alt_agl_m
    rel = MavFrame.GLOBAL_RELATIVE_ALT
    if centre_ne_m is None:
        n, e, _ = parked_lot_centre_ne_m(scenario)
        centre_ne_m = (n, e)

    def waypoint(ne: np.ndarray) -> MissionItem:
        lat, lon, _ = pymap3d.ned2geodetic(float(ne[0]), float(ne[1]), 0.0, o.lat_deg, o.lon_deg, o.alt_amsl_m)
        return MissionItem(0, MavCmd.NAV_WAYPOINT, frame=rel, x=round(float(lat) * 1e7), y=round(float(lon) * 1e7),
                           z=alt_m)

    def do(command: int, *params: float) -> MissionItem:
        p = [*params, 0.0, 0.0, 0.0, 0.0][:4]
        return MissionItem(0, command, frame=MavFrame.MISSION, param1=p[0], param2=p[1], param3=p[2], param4=p[3])

    items = [MissionItem(0, MavCmd.NAV_TAKEOFF, frame=rel, x=round(o.lat_deg * 1e7), y=round(o.lon_deg * 1e7),
                         z=alt_m)]
    phases = calibration_waypoints(centre_ne_m)
    for k, (_, speed, points) in enumerate(phases):
        items.append(waypoint(points[0]))  # the phase's start, at the previous speed
        items.append(do(MavCmd.DO_CHANGE_SPEED, 1, speed, -1))
        if k == 0:
            items.append(do(MavCmd.USER_1, 1))
        items += [waypoint(p) for p in points[1:]]
    items += [do(MavCmd.USER_1, 0), do(MavCmd.DO_CHANGE_SPEED, 1, mission.transit_speed_m_s, -1),
              MissionItem(0, MavCmd.NAV_RETURN_TO_LAUNCH, frame=MavFrame.MISSION)]
    return plan_of_items(items, home=(o.lat_deg, o.lon_deg, o.alt_amsl_m), cruise_speed_m_s=mission.transit_speed_m_s,
                         hover_speed_m_s=mission.transit_speed_m_s)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="write a boresight calibration flight over a scenario's parked "
                                            "vehicles as a QGroundControl plan")
    p.add_argument("scenario", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--centre", type=float, nargs=2, metavar=("NORTH_M", "EAST_M"),
                   help="lot centre, metres north/east of home (default: the densest parked lot near home)")
    args = p.parse_args(argv)
    scenario = load_scenario(args.scenario)
    centre = (float(args.centre[0]), float(args.centre[1])) if args.centre else None
    try:
        write_plan(args.out, calibration_plan(scenario, centre))
    except ValueError as exc:
        print(f"calibration plan: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
