"""Scenario files: the shipped ones load, bad ones fail naming file, key and what is allowed."""

from __future__ import annotations

from pathlib import Path

import pytest

from sitl.scenario import Scenario, ScenarioError, load_scenario, scenario_from_mapping

SCENARIOS = Path(__file__).resolve().parents[2] / "config" / "scenarios"


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.name)
def test_shipped_scenarios_load(path: Path) -> None:
    scenario = load_scenario(path)
    assert isinstance(scenario, Scenario)
    assert scenario.name == path.stem


def test_demo_values() -> None:
    demo = load_scenario(SCENARIOS / "demo.toml")
    assert demo.mission.survey.alt_agl_m == 100.0
    assert demo.autopilot.rates.attitude_hz == 50.0
    assert demo.autopilot.boot_offset_ms == 123456.0
    assert demo.mission.survey.turn_bank_deg < 30.0


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_unknown_key_names_file_and_key(tmp_path: Path) -> None:
    path = _write(tmp_path, "[mission.survey]\nalt_agl = 100\n")
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert str(path) in str(err.value)
    assert "mission.survey.alt_agl: unknown key" in str(err.value)


def test_out_of_range_value_names_key_and_range(tmp_path: Path) -> None:
    path = _write(tmp_path, "[faults]\nloss_fraction = 1.5\n")
    with pytest.raises(ScenarioError, match=r"faults.loss_fraction = 1.5: .*less than 1"):
        load_scenario(path)


def test_unflyable_turn_is_explained() -> None:
    with pytest.raises(ScenarioError, match=r"lane_spacing_m=10.0 needs .* deg of bank"):
        scenario_from_mapping({"mission": {"survey": {"ground_speed_m_s": 20, "lane_spacing_m": 10}}})


def test_missing_and_invalid_files(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="scenario file not found"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(_write(tmp_path, "[origin\n"))


def test_bad_param_name() -> None:
    with pytest.raises(ScenarioError, match=r"autopilot\.params"):
        scenario_from_mapping({"autopilot": {"params": {"A_NAME_LONGER_THAN_16": 1.0}}})


def test_defaults_file_documents_the_model_defaults() -> None:
    documented = load_scenario(SCENARIOS / "defaults.toml")
    assert documented.model_dump(exclude={"name"}) == Scenario().model_dump(exclude={"name"})
