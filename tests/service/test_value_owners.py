"""One owner per value (issue 15 part 1): parameters take their defaults from the section that
owns the value, a ground station's change persists and wins, SIGHUP changes only unset ones,
and contradictions between sections are configuration errors (exit 2, key named)."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from payload_app.config import ConfigError, PayloadConfig, config_from_mapping, load_config
from payload_app.control.parameters import (
    PARAM_CONFIRM_HITS,
    PARAM_MIN_CONFIDENCE,
    ParameterTable,
    payload_parameters,
)
from payload_app.control.settings import ControlSettings
from payload_app.detect.settings import DetectorSettings
from payload_app.report.settings import ReportSettings
from payload_app.service.reload import apply_reload
from payload_app.track.settings import TrackerSettings
from tests.control.harness import D, control_rig

REPO = Path(__file__).resolve().parents[2]


def _problems(data: dict[str, Any]) -> list[str]:
    with pytest.raises(ConfigError) as err:
        config_from_mapping(data, "p.toml")
    return err.value.problems


def test_parameters_take_their_defaults_from_the_owning_sections() -> None:
    specs = {s.name: s for s in payload_parameters(
        ControlSettings(detection_enabled_at_start=True), ReportSettings(report_rate_hz=4.0),
        DetectorSettings(score_threshold=0.05), TrackerSettings(confirm_hits=7))}
    assert specs["DET_ENABLE"].default == 1.0 and specs["RPT_RATE_HZ"].default == 4.0
    assert specs[PARAM_MIN_CONFIDENCE].default == 0.05 and specs[PARAM_CONFIRM_HITS].default == 7
    assert specs["ADSB_MIRROR"].default == 0.0


@pytest.mark.parametrize(("section", "key"), [("control", "min_confidence"), ("control", "track_confirm_hits"),
                                              ("control", "adsb_mirror_at_start"),
                                              ("control", "supervisor_component_id"),
                                              ("report", "supervisor_component_id")])
def test_second_owners_are_gone(section: str, key: str) -> None:
    problems = _problems({section: {key: 1}})
    assert any(f"{section}.{key}: unknown key" in p for p in problems), problems


def test_shipped_floor_feeds_the_trackers_low_score_pass() -> None:
    for cfg in (PayloadConfig(), load_config(REPO / "config" / "sitl.toml", environ={}),
                load_config(REPO / "config" / "payload.example.toml", environ={})):
        assert cfg.detector.score_threshold <= cfg.tracker.low_score < cfg.tracker.high_score


CONTRADICTIONS = {
    "floor_above_low_score": ({"detector": {"score_threshold": 0.3}}, "detector.score_threshold = 0.3"),
    "camera_not_on_link": ({"link": {"camera_component_ids": [100, 101]}}, "control.cameras = [100, 101, 102]"),
    "report_camera_not_on_link": ({"report": {"camera_component_id": 105}}, "report.camera_component_id = 105"),
    "mirror_without_url": ({"report": {"adsb_mirror_enabled": True}}, "report.adsb_mirror_enabled = True"),
    "mirror_is_autopilot": ({"link": {"url": "udpout:127.0.0.1:14550"},
                             "report": {"adsb_mirror_url": "udpout:127.0.0.1:14550"}}, "report.adsb_mirror_url"),
}


@pytest.mark.parametrize("case", sorted(CONTRADICTIONS))
def test_contradictions_between_sections_are_config_errors(case: str) -> None:
    data, key = CONTRADICTIONS[case]
    problems = _problems(data)
    assert len(problems) == 1 and problems[0].startswith(f"p.toml: {key}"), problems


def test_check_config_exits_2_on_a_contradiction(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[detector]\nscore_threshold = 0.4\n[report]\nadsb_mirror_enabled = true\n")
    result = subprocess.run([sys.executable, "-m", "payload_app", "check-config", str(path)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 2 and "detector.score_threshold = 0.4" in lines[0] and "adsb_mirror_enabled" in lines[1]


def test_only_values_a_ground_station_set_persist(tmp_path: Path) -> None:
    path = tmp_path / "parameters.json"
    table = ParameterTable(payload_parameters(tracker=TrackerSettings(confirm_hits=3)), path)
    table.set(PARAM_CONFIRM_HITS, 5)
    table.close()  # saving is asynchronous (a worker thread, coalesced); close writes what is pending
    assert json.loads(path.read_text()) == {PARAM_CONFIRM_HITS: 5.0}
    # Next start with a new profile: the GCS value wins, the untouched parameter follows the profile.
    again = ParameterTable(payload_parameters(detector=DetectorSettings(score_threshold=0.05),
                                              tracker=TrackerSettings(confirm_hits=9)), path)
    assert again.get(PARAM_CONFIRM_HITS) == 5 and again.overridden(PARAM_CONFIRM_HITS)
    assert again.get(PARAM_MIN_CONFIDENCE) == 0.05 and not again.overridden(PARAM_MIN_CONFIDENCE)


def test_reload_moves_the_floor_unless_the_ground_station_set_it(tmp_path: Path) -> None:
    old = PayloadConfig()
    new = config_from_mapping({"detector": {"score_threshold": 0.08}})
    params = ParameterTable(payload_parameters(old.control, old.report, old.detector, old.tracker), None)
    seen: list[tuple[str, float]] = []
    params.on_change(lambda name, value: seen.append((name, value)))
    applied, _ = apply_reload(SimpleNamespace(cfg=old, params=params), new)  # type: ignore[arg-type]
    assert applied == ["detector.score_threshold"] and params.get(PARAM_MIN_CONFIDENCE) == 0.08
    assert seen == [(PARAM_MIN_CONFIDENCE, 0.08)]  # the service's listener retunes the detector
    params.set(PARAM_MIN_CONFIDENCE, 0.02)
    apply_reload(SimpleNamespace(cfg=new, params=params), old)  # type: ignore[arg-type]
    assert params.get(PARAM_MIN_CONFIDENCE) == 0.02  # the ground station's value stays in force


def test_control_answers_on_the_links_supervisor_component(tmp_path: Path) -> None:
    """``[link] supervisor_component_id`` is the only owner: control follows it (no 191 elsewhere)."""

    async def scenario() -> None:
        async with control_rig(tmp_path, supervisor_component_id=150) as rig:
            start = len(rig.client.received)
            rig.client.send(D.MAVLink_param_request_read_message(1, 150, b"DET_ENABLE", -1))
            echo = await rig.client.expect("PARAM_VALUE", start=start)
            assert echo.get_srcComponent() == 150
            start = len(rig.client.received)
            rig.client.send(D.MAVLink_param_request_read_message(1, 191, b"DET_ENABLE", -1))
            await asyncio.sleep(0.3)
            assert rig.client.of_type("PARAM_VALUE", start) == []  # 191 is nobody now

    asyncio.run(scenario())


def test_sitl_has_no_hard_coded_supervisor_id() -> None:
    offenders = [f"{p.relative_to(REPO)}:{n}" for p in sorted((REPO / "sitl").rglob("*.py"))
                 for n, line in enumerate(p.read_text().splitlines(), 1) if "191" in line]
    assert offenders == []
