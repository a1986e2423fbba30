"""QGroundControl plan files: the demo plan, round trips, and bad files (exit 2 with the line and reason)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import pytest

from payload_app.cli import main
from payload_app.missions.items import MavCmd, MavFrame, MissionItem
from payload_app.missions.plan_file import (
    MAV_AUTOPILOT_PX4,
    PlanError,
    parse_plan,
    plan_of_items,
    read_plan,
    write_plan,
)
from sitl.scenario import load_scenario
from sitl.survey_plan import survey_plan, survey_waypoints_ned_m

REPO = Path(__file__).resolve().parents[2]
DEMO_PLAN = REPO / "config" / "missions" / "demo.plan"
DEMO_SCENARIO = REPO / "config" / "scenarios" / "demo.toml"


def test_demo_plan_is_the_demo_scenarios_survey() -> None:
    scenario = load_scenario(DEMO_SCENARIO)
    assert scenario.mission_file is not None and scenario.mission_file.resolve() == DEMO_PLAN.resolve()
    assert json.loads(DEMO_PLAN.read_text()) == survey_plan(scenario), "regenerate: python -m sitl.survey_plan"
    plan = read_plan(DEMO_PLAN)
    o, survey = scenario.origin, scenario.mission.survey
    assert (plan.home_lat_deg, plan.home_lon_deg, plan.home_alt_amsl_m) == (o.lat_deg, o.lon_deg, o.alt_amsl_m)
    commands = [it.command for it in plan.items]
    assert commands[0] == MavCmd.NAV_TAKEOFF and commands[-1] == MavCmd.NAV_RETURN_TO_LAUNCH
    waypoints = [it for it in plan.items if it.command == MavCmd.NAV_WAYPOINT]
    assert all(it.z == survey.alt_agl_m and it.frame == MavFrame.GLOBAL_RELATIVE_ALT for it in waypoints)
    ned = np.array([pymap3d.geodetic2ned(w.lat_deg, w.lon_deg, o.alt_amsl_m, o.lat_deg, o.lon_deg, o.alt_amsl_m)
                    for w in waypoints])
    np.testing.assert_allclose(ned[:, :2], survey_waypoints_ned_m(scenario)[:, :2], atol=0.02)
    # detection on at the first survey waypoint, off after the last one
    on = commands.index(MavCmd.USER_1)
    off = len(commands) - 1 - commands[::-1].index(MavCmd.USER_1)
    first_wp = commands.index(MavCmd.NAV_WAYPOINT)
    last_wp = len(commands) - 1 - commands[::-1].index(MavCmd.NAV_WAYPOINT)
    assert not any(plan.items[i].is_nav for i in range(first_wp + 1, on)) and plan.items[on].param1 == 1
    assert last_wp < off and not any(plan.items[i].is_nav for i in range(last_wp + 1, off))
    assert plan.items[off].param1 == 0


def test_round_trip_and_home_item_per_firmware(tmp_path: Path) -> None:
    items = [MissionItem(0, MavCmd.NAV_TAKEOFF, z=30.0),
             MissionItem(1, MavCmd.NAV_WAYPOINT, x=473980000, y=85460000, z=30.0, param2=4.0),
             MissionItem(2, MavCmd.DO_SET_CAM_TRIGG_DIST, frame=MavFrame.MISSION, param1=15.0, param3=1.0),
             MissionItem(3, MavCmd.NAV_LAND)]
    path = tmp_path / "m.plan"
    write_plan(path, plan_of_items(items, home=(47.39, 8.54, 488.0)))
    plan = read_plan(path)
    assert [it.command for it in plan.items] == [it.command for it in items]
    assert plan.items[1] == items[1]
    ardupilot = plan.for_autopilot(3)
    assert len(ardupilot) == 5 and ardupilot[0].frame == MavFrame.GLOBAL_INT and ardupilot[0].z == 488.0
    assert [it.seq for it in ardupilot] == list(range(5)) and ardupilot[1].current == 1
    px4 = plan.for_autopilot(MAV_AUTOPILOT_PX4)
    assert len(px4) == 4 and px4[0].command == MavCmd.NAV_TAKEOFF and px4[0].current == 1


BAD_PLANS = [
    ('{"fileType": "Plan",\n "mission": {"items": [\n  {"type": "SimpleItem",, "command": 16}\n]}}',
     "line 3 column 25: Expecting property name"),
    ('{"fileType": "Plan", "mission": {"plannedHomePosition": [47, 8, 488], "items": [{"type": "SimpleItem", '
     '"command": 16, "params": [0, 0, 0, 0, 47.1]}]}}', "mission.items[0].params: allowed a list of 7"),
    ('{"fileType": "Plan", "mission": {"plannedHomePosition": [47, 8, 488], "items": [{"type": "ComplexItem", '
     '"complexItemType": "StructureScan"}]}}', "mission.items[0]: complex item 'StructureScan'"),
    ('{"fileType": "Mission"}', "fileType"),
    ('{"fileType": "Plan", "mission": {"plannedHomePosition": [47, 8, 488], "items": [{"type": "SimpleItem", '
     '"command": 16, "frame": 3, "params": [0, 0, 0, 0, 123.0, 8.0, 50]}]}}', "mission.items[0].params[4]"),
]


@pytest.mark.parametrize(("text", "reason"), BAD_PLANS)
def test_bad_plan_raises_with_where_and_why(text: str, reason: str) -> None:
    with pytest.raises(PlanError, match=reason.replace("[", r"\[").replace("]", r"\]").replace("(", r"\(")):
        parse_plan(text, "bad.plan")


def test_unparsable_plan_exits_2_naming_line_and_reason(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.plan"
    bad.write_text(BAD_PLANS[0][0])
    assert main(["gcs", "--listen", "udpout:127.0.0.1:9", "--upload-mission", str(bad), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert f"{bad}: line 3 column 25: Expecting property name" in err
    assert main(["sitl", "run", "--mission", str(bad), "--out", str(tmp_path / "out"), "--duration", "1"]) == 2
    assert "line 3 column 25" in capsys.readouterr().err


def test_gcs_uploads_and_starts_a_plan_and_shows_progress(free_udp_port: Any, capsys: pytest.CaptureFixture[str]) \
        -> None:
    from sitl.autopilot.stub import AutopilotStub
    from sitl.hub import UdpHub

    scenario = load_scenario(DEMO_SCENARIO)
    with UdpHub("127.0.0.1", free_udp_port()) as hub, \
            AutopilotStub(scenario, port=hub.port, seed=4, hold_until_mission=True) as stub:
        code = main(["gcs", "--listen", f"udpout:127.0.0.1:{hub.port}", "--upload-mission", str(DEMO_PLAN),
                     "--duration", "8", "--refresh", "0.5"])
        assert code == 0, capsys.readouterr().err
        assert list(stub.missions.items) == read_plan(DEMO_PLAN).for_autopilot(3)
        assert stub.missions.flying_mission and stub.missions.mode == "auto"
    out = capsys.readouterr().out
    assert "mission of 23 items uploaded" in out
    assert "mission: item 1 of 23 (active)" in out or "mission: item 2 of 23 (active)" in out
