"""The error budget: [errors] keys, Gauss-Markov telemetry errors, legacy keys, terrain relief."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from payload_app.tomlcompat import tomllib
from sitl.autopilot.errors import GaussMarkov, TelemetryErrors
from sitl.autopilot.trajectory import Trajectory
from sitl.scenario import ErrorSettings, ScenarioError, load_scenario, scenario_from_mapping
from sitl.world.world import World

SCENARIOS = Path(__file__).resolve().parents[2] / "config" / "scenarios"
ISSUE_KEYS = {"attitude_noise_deg", "attitude_bias_deg", "heading_bias_deg", "bias_tau_s", "gps_noise_m", "gps_tau_s",
              "altitude_bias_m", "mount_misalignment_deg", "exposure_latency_ms", "exposure_jitter_ms", "focal_error",
              "principal_point_error_px", "terrain_relief_m"}


def test_defaults_file_documents_every_error_key_at_zero() -> None:
    raw = tomllib.loads((SCENARIOS / "defaults.toml").read_text())["errors"]
    assert set(raw) == set(ErrorSettings.model_fields) == ISSUE_KEYS
    assert ErrorSettings(**raw) == ErrorSettings()
    assert ErrorSettings().is_ideal


def test_field_scenario_sets_every_source_and_ideal_keeps_the_old_world() -> None:
    field = load_scenario(SCENARIOS / "field.toml").errors
    for key in ISSUE_KEYS:
        value = getattr(field, key)
        assert (any(value) if isinstance(value, tuple) else value != 0), key
    ideal = load_scenario(SCENARIOS / "ideal.toml")
    assert ideal.errors == ErrorSettings(attitude_noise_deg=0.05)
    assert ideal.world.terrain.kind == "flat"


def test_gauss_markov_is_stationary_with_its_correlation_time() -> None:
    gm = GaussMarkov(2.0, 30.0, 2, np.random.default_rng(1))
    t = np.arange(0.0, 30000.0, 1.0)
    x = np.array([gm.value_at(s) for s in t])
    assert np.allclose(x.std(axis=0), 2.0, rtol=0.1)
    lag = 30
    rho = np.corrcoef(x[:-lag, 0], x[lag:, 0])[0, 1]
    assert rho == pytest.approx(np.exp(-1.0), abs=0.08)
    again = GaussMarkov(2.0, 30.0, 2, np.random.default_rng(1))
    np.testing.assert_array_equal(again.value_at(1234.5), gm.value_at(1234.5))  # a function of seed and time


def test_zero_tau_means_constant_bias_or_white_noise() -> None:
    const = GaussMarkov(1.0, 0.0, 1, np.random.default_rng(2))
    assert const.value_at(0.0) == const.value_at(500.0) != 0.0
    white = GaussMarkov(1.0, 0.0, 1, np.random.default_rng(2), zero_tau="white")
    draws = np.array([white.value_at(10.0)[0] for _ in range(2000)])
    assert draws.std() == pytest.approx(1.0, rel=0.1) and abs(np.corrcoef(draws[:-1], draws[1:])[0, 1]) < 0.1


def test_telemetry_errors_shift_what_is_sent_not_the_truth() -> None:
    scenario = scenario_from_mapping({"errors": {"heading_bias_deg": 1.0, "attitude_bias_deg": 0.3,
                                                 "bias_tau_s": 300.0, "gps_noise_m": 1.0, "gps_tau_s": 60.0,
                                                 "altitude_bias_m": 1.0}})
    traj = Trajectory(scenario)
    errs = TelemetryErrors(scenario.errors, scenario.autopilot, scenario.origin, np.random.default_rng(5))
    state = traj.state_at(30.0)
    sent = errs.attitude(state.q_ned_frd, 30.0).as_euler("ZYX")[::-1]
    true = np.array(state.roll_pitch_yaw_rad)
    np.testing.assert_allclose(sent - true, errs.attitude_bias_rad(30.0), atol=1e-9)
    lat, _, alt, rel = errs.position(state, 30.0)
    bias = errs.altitude_bias.value_at(30.0)[0]
    assert alt - state.alt_amsl_m == pytest.approx(bias) and rel - state.alt_rel_home_m == pytest.approx(bias)
    dn, _ = errs.gps.value_at(30.0)
    assert (lat - state.lat_deg) * 111_200 == pytest.approx(dn, abs=0.02)
    told = errs.told_state(state, 30.0, home_alt_amsl_m=12.0)  # what lockstep and the error budget tell the payload
    assert (told.t_boot_ms, told.lat_deg, told.alt_amsl_m, told.home_alt_amsl_m) == (30_000.0, lat, alt, 12.0)
    assert told.vel_ned_m_s == state.vel_ned_m_s
    told_rpy = Rotation.from_quat(told.q_ned_frd, scalar_first=True).as_euler("ZYX")[::-1]
    np.testing.assert_allclose(told_rpy - true, errs.attitude_bias_rad(30.0), atol=1e-9)
    series = errs.series(0.0, 10.0)
    assert len(series["t_sim_s"]) == 11 and series["heading_bias_deg"][3] == pytest.approx(
        np.degrees(errs.attitude_bias_rad(3.0)[2]), abs=1e-3)


def test_legacy_autopilot_noise_keys_map_with_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="sitl.scenario"):
        s = scenario_from_mapping({"autopilot": {"attitude_noise_deg": 0.2, "position_noise_m": 0.5}})
    assert s.errors.attitude_noise_deg == 0.2 and s.errors.gps_noise_m == 0.5 and s.errors.gps_tau_s == 0.0
    assert s.autopilot.attitude_noise_deg == 0.0
    assert "autopilot.attitude_noise_deg is deprecated" in caplog.text
    with pytest.raises(ScenarioError, match=r"both set; keep errors\.attitude_noise_deg"):
        scenario_from_mapping({"autopilot": {"attitude_noise_deg": 0.2}, "errors": {"attitude_noise_deg": 0.1}})


def test_terrain_relief_shapes_the_world_peak_to_peak() -> None:
    s = scenario_from_mapping({"errors": {"terrain_relief_m": 10.0},
                               "world": {"size_m": 400.0, "traffic": {"moving": 0, "parked": 0}}})
    assert s.world.terrain.kind == "grid" and s.world.terrain.relief_m == 10.0
    world = World(s.world)
    axis = np.linspace(-200.0, 200.0, 161)
    h = world.terrain.height_m(*np.meshgrid(axis, axis))
    assert h.max() - h.min() == pytest.approx(10.0, abs=0.1)
    assert world.terrain.height_m(0.0, 0.0) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ScenarioError, match="both shape the ground"):
        scenario_from_mapping({"errors": {"terrain_relief_m": 5.0}, "world": {"terrain": {"kind": "slope"}}})


def test_bad_error_values_name_the_key() -> None:
    with pytest.raises(ScenarioError, match=r"errors\.mount_misalignment_deg"):
        scenario_from_mapping({"errors": {"mount_misalignment_deg": [0.5, 0.5]}})
    with pytest.raises(ScenarioError, match=r"errors\.focal_error"):
        scenario_from_mapping({"errors": {"focal_error": 2.0}})
