"""The true trajectory: deterministic, physically consistent, flying the mission it was given."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pymap3d
import pytest

from sitl.autopilot.trajectory import Trajectory
from sitl.scenario import GRAVITY_M_S2, Scenario, load_scenario

DEMO = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "demo.toml"


@pytest.fixture(scope="module")
def demo() -> Scenario:
    return load_scenario(DEMO)


@pytest.fixture(scope="module")
def traj(demo: Scenario) -> Trajectory:
    return Trajectory(demo, seed=3)


def _no_wobble(s: Scenario) -> Scenario:
    ap = s.autopilot.model_copy(update={"wobble_amplitude_deg": 0.0})
    return s.model_copy(update={"autopilot": ap})


def test_deterministic_in_scenario_and_seed(demo: Scenario, traj: Trajectory) -> None:
    t = np.linspace(0, 60, 50)
    a = traj.states_at(t)
    b = Trajectory(demo, seed=3).states_at(t)
    np.testing.assert_array_equal(a.q_ned_frd, b.q_ned_frd)
    np.testing.assert_array_equal(a.pos_ned_m, b.pos_ned_m)
    c = Trajectory(demo, seed=4).states_at(t)
    assert not np.allclose(a.q_ned_frd, c.q_ned_frd)  # the seed drives the wobble
    np.testing.assert_array_equal(a.pos_ned_m, c.pos_ned_m)


def test_scalar_matches_vectorised(traj: Trajectory) -> None:
    batch = traj.states_at([12.3, 33.3])
    one = traj.state_at(33.3)
    assert one == batch[1]
    assert one.t_s == 33.3
    assert np.isclose(np.linalg.norm(one.q_ned_frd), 1.0)


def test_velocity_and_acceleration_are_derivatives(traj: Trajectory) -> None:
    t = np.arange(1.0, 100.0, 0.37)
    h = 1e-3
    s, plus, minus = traj.states_at(t), traj.states_at(t + h), traj.states_at(t - h)
    np.testing.assert_allclose((plus.pos_ned_m - minus.pos_ned_m) / (2 * h), s.vel_ned_m_s, atol=1e-3)
    np.testing.assert_allclose((plus.vel_ned_m_s - minus.vel_ned_m_s) / (2 * h), s.acc_ned_m_s2, atol=1e-2)


def test_body_rates_match_attitude_change(traj: Trajectory) -> None:
    from scipy.spatial.transform import Rotation

    t = np.arange(2.0, 90.0, 1.3)
    h = 0.01
    r0 = Rotation.from_quat(traj.states_at(t - h).q_ned_frd, scalar_first=True)
    r1 = Rotation.from_quat(traj.states_at(t + h).q_ned_frd, scalar_first=True)
    expected = (r0.inv() * r1).as_rotvec() / (2 * h)
    np.testing.assert_allclose(traj.states_at(t).rates_frd_rad_s, expected, atol=2e-3)


def test_bank_matches_turn_rate(demo: Scenario) -> None:
    traj = Trajectory(_no_wobble(demo))
    t = np.arange(20.0, 64.0, 0.1)
    s = traj.states_at(t)
    course = np.unwrap(np.arctan2(s.vel_ned_m_s[:, 1], s.vel_ned_m_s[:, 0]))
    omega = np.gradient(course, t)
    speed = np.hypot(s.vel_ned_m_s[:, 0], s.vel_ned_m_s[:, 1])
    turning = np.abs(omega) > 0.3  # mid-turn (0.4 rad/s at 10 m/s on a 25 m radius)
    assert turning.sum() > 50
    expected = np.degrees(np.arctan(speed * omega / GRAVITY_M_S2))
    roll = np.degrees(s.roll_pitch_yaw_rad[:, 0])
    np.testing.assert_allclose(roll[turning], expected[turning], atol=0.5)
    assert 15.0 < np.abs(roll[turning]).max() < 30.0


def test_yaw_follows_course_and_crosses_180(traj: Trajectory) -> None:
    survey = traj.phase_named("survey")
    t = np.arange(survey.t_start_s, survey.t_end_s, 0.05)
    s = traj.states_at(t)
    yaw = s.roll_pitch_yaw_rad[:, 2]
    jumps = np.abs(np.diff(yaw)) > np.pi  # a wrap from ~+180 to ~-180 deg or back
    assert jumps.any(), "demo yaw never crosses +-180 deg"
    moving = np.hypot(s.vel_ned_m_s[:, 0], s.vel_ned_m_s[:, 1]) > 5.0
    course = np.arctan2(s.vel_ned_m_s[:, 1], s.vel_ned_m_s[:, 0])
    err = np.degrees(np.angle(np.exp(1j * (yaw - course))))[moving]
    assert np.abs(err).max() < 2.0  # wobble (0.25 deg on yaw) plus smoothing


def test_survey_at_100_m_agl(traj: Trajectory, demo: Scenario) -> None:
    survey = traj.phase_named("survey")
    s = traj.states_at(np.arange(survey.t_start_s + 3, survey.t_end_s - 3, 0.5))
    np.testing.assert_allclose(s.alt_rel_home_m, 100.0, atol=1e-6)
    np.testing.assert_allclose(s.alt_amsl_m, demo.origin.alt_amsl_m + 100.0, atol=0.05)
    speed = np.hypot(s.vel_ned_m_s[:, 0], s.vel_ned_m_s[:, 1])
    assert np.percentile(speed, 90) == pytest.approx(10.0, abs=0.02)  # lanes; turns are ~3 % slower
    off_nadir = np.degrees(np.arccos(np.clip(_body_down_z(s.q_ned_frd), -1, 1)))
    assert off_nadir.max() < 30.0


def _body_down_z(q: np.ndarray) -> np.ndarray:
    """NED-down component of the body down axis (cos of the tilt), from (w, x, y, z)."""
    _w, x, y, _ = q.T
    return 1.0 - 2.0 * (x * x + y * y)


def test_geodetic_matches_pymap3d(traj: Trajectory, demo: Scenario) -> None:
    s = traj.state_at(40.0)
    n, e, d = pymap3d.geodetic2ned(
        s.lat_deg, s.lon_deg, s.alt_amsl_m, demo.origin.lat_deg, demo.origin.lon_deg, demo.origin.alt_amsl_m
    )
    np.testing.assert_allclose([n, e, d], s.pos_ned_m, atol=1e-6)


def test_full_mission_takes_off_and_lands() -> None:
    scenario = Scenario()  # defaults: start on the ground, survey, return to launch
    traj = Trajectory(scenario)
    names = [p.name for p in traj.phases]
    assert names[0] == "ground" and names[-1] == "landed"
    assert {"climb", "transit", "survey", "return", "descend"} <= set(names)
    start, end = traj.state_at(0.0), traj.state_at(traj.duration_s + 100.0)
    assert not start.armed and not end.armed
    assert traj.state_at(traj.phase_named("survey").t_start_s + 5).armed
    np.testing.assert_allclose(end.pos_ned_m, 0.0, atol=1e-3)
    np.testing.assert_allclose(start.roll_pitch_yaw_rad[:2], 0.0, atol=1e-6)  # level, no wobble on ground


def test_unknown_phase_is_named(traj: Trajectory) -> None:
    with pytest.raises(ValueError, match="no phase 'cruise'"):
        traj.phase_named("cruise")


def test_fixed_wing_pitch_follows_flight_path_and_banks_in_turns() -> None:
    plane = load_scenario(DEMO.parent / "px4_plane.toml")
    ap = plane.autopilot.model_copy(update={"wobble_amplitude_deg": 0.0})
    traj = Trajectory(plane.model_copy(update={"autopilot": ap}))
    survey = traj.phase_named("survey")
    s = traj.states_at(np.arange(survey.t_start_s + 2, survey.t_end_s - 2, 0.1))
    rpy = np.degrees(s.roll_pitch_yaw_rad)
    np.testing.assert_allclose(rpy[:, 1], 0.0, atol=1e-6)  # level flight: zero flight-path angle
    assert 20.0 < np.abs(rpy[:, 0]).max() < 26.0  # 18 m/s on a 75 m radius: 23.8 deg
