"""The TRUE flight of the simulated vehicle: the shared ground truth of the simulator.

``Trajectory(scenario, seed).state_at(t_s)`` is a pure, deterministic function of the scenario,
the seed and ``t_s``, the sim time in seconds since the autopilot stub started. The autopilot
stub reports it (with noise), the synthetic cameras render at it and the tests compare the
payload's estimates against it. Keep this API stable.

How it is made: the mission timeline (:mod:`sitl.autopilot.mission_plan`) is sampled every
50 ms, smoothed with a Gaussian (sigma 0.6 s, so curvature and acceleration are continuous) and
fitted with a cubic spline, whose derivatives are the velocity and acceleration. Yaw follows the
course over ground (smoothly interpolated through hovers and vertical legs). Attitude follows
from the motion (:mod:`sitl.autopilot.attitude`: thrust-vector law for a multirotor, so a level
coordinated turn banks atan(v * omega / g)) plus a deterministic seeded wobble while airborne.

Frames and units: ``pos_ned_m`` is local NED about home on the ground (metres; down negative
above ground); geodetic values come from pymap3d with the home ``alt_amsl_m`` used as the
ellipsoidal height (the simulated world has zero geoid separation); ``alt_rel_home_m`` is
``-pos_ned_m[2]``; ``q_ned_frd`` is scalar first (w, x, y, z), w >= 0, rotating body FRD into NED;
``rates_frd_rad_s`` are body rates (roll, pitch, yaw rate about FRD axes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from sitl.autopilot.attitude import (
    Wobble,
    apply_body_offsets,
    body_rates_frd_rad_s,
    euler_rpy_rad,
    fixed_wing_attitude,
    multirotor_attitude,
    quaternion_wxyz,
)
from sitl.autopilot.mission_plan import Segment, build_timeline, sample_timeline
from sitl.scenario import Scenario

TABLE_DT_S = 0.05
POSITION_SIGMA_S = 0.6
YAW_SIGMA_S = 0.5
COURSE_MIN_SPEED_M_S = 0.5
"""Below this ground speed the course is undefined and yaw is interpolated instead."""
RATE_STEP_S = 0.005
WOBBLE_FULL_ALT_M = 2.0
"""The wobble fades in over the first metres above ground (none on the ground)."""
ARMED_MARGIN_S = 1.0


@dataclass(frozen=True)
class Phase:
    """A named stretch of the mission in sim time: ground, climb, hover, transit, survey, return,
    descend or landed."""

    name: str
    t_start_s: float
    t_end_s: float


@dataclass(frozen=True)
class TrueState:
    """The true vehicle state at sim time ``t_s`` (see the module docstring for frames)."""

    t_s: float
    """Sim time, seconds since the stub started (as requested, even when clamped)."""
    pos_ned_m: tuple[float, float, float]
    """Local NED about home on the ground, metres (down negative above ground)."""
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    alt_rel_home_m: float
    """Height above home, ``-pos_ned_m[2]``."""
    vel_ned_m_s: tuple[float, float, float]
    acc_ned_m_s2: tuple[float, float, float]
    """Kinematic acceleration in NED (gravity not included)."""
    q_ned_frd: tuple[float, float, float, float]
    """(w, x, y, z), w >= 0: rotates body FRD vectors into NED."""
    rates_frd_rad_s: tuple[float, float, float]
    """Body angular rates about forward, right, down (rad/s)."""
    phase: str = ""
    """Mission phase name (see :class:`Phase`)."""
    armed: bool = True

    @property
    def roll_pitch_yaw_rad(self) -> tuple[float, float, float]:
        """ZYX Euler angles of ``q_ned_frd``; yaw in (-pi, pi]."""
        rot = Rotation.from_quat([self.q_ned_frd], scalar_first=True)
        r, p, y = euler_rpy_rad(rot)[0]
        return float(r), float(p), float(y)

    @property
    def ground_speed_m_s(self) -> float:
        return float(np.hypot(self.vel_ned_m_s[0], self.vel_ned_m_s[1]))


@dataclass(frozen=True, eq=False)
class TrueStates:
    """True states at N sim times (vectorised :class:`TrueState`).

    Shapes: ``t_s``, ``lat_deg``, ``lon_deg``, ``alt_amsl_m``, ``alt_rel_home_m``, ``armed`` (N,);
    ``pos_ned_m``, ``vel_ned_m_s``, ``acc_ned_m_s2``, ``rates_frd_rad_s`` (N, 3); ``q_ned_frd`` (N, 4).
    """

    t_s: np.ndarray
    pos_ned_m: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_amsl_m: np.ndarray
    alt_rel_home_m: np.ndarray
    vel_ned_m_s: np.ndarray
    acc_ned_m_s2: np.ndarray
    q_ned_frd: np.ndarray
    rates_frd_rad_s: np.ndarray
    phase: tuple[str, ...]
    armed: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def roll_pitch_yaw_rad(self) -> np.ndarray:
        """ZYX Euler angles, shape (N, 3); yaw in (-pi, pi]."""
        return euler_rpy_rad(Rotation.from_quat(self.q_ned_frd, scalar_first=True))

    def __getitem__(self, i: int) -> TrueState:
        def vec(a: np.ndarray) -> tuple[float, ...]:
            return tuple(float(x) for x in a[i])

        return TrueState(
            t_s=float(self.t_s[i]),
            pos_ned_m=vec(self.pos_ned_m),  # type: ignore[arg-type]
            lat_deg=float(self.lat_deg[i]),
            lon_deg=float(self.lon_deg[i]),
            alt_amsl_m=float(self.alt_amsl_m[i]),
            alt_rel_home_m=float(self.alt_rel_home_m[i]),
            vel_ned_m_s=vec(self.vel_ned_m_s),  # type: ignore[arg-type]
            acc_ned_m_s2=vec(self.acc_ned_m_s2),  # type: ignore[arg-type]
            q_ned_frd=vec(self.q_ned_frd),  # type: ignore[arg-type]
            rates_frd_rad_s=vec(self.rates_frd_rad_s),  # type: ignore[arg-type]
            phase=self.phase[i],
            armed=bool(self.armed[i]),
        )


class Trajectory:
    """The true flight of ``scenario`` (deterministic in ``seed``, which only drives the wobble).

    Times outside [0, :attr:`duration_s`] are clamped: before 0 is the start state, after the
    end the vehicle stays where the mission left it (landed at home when it returns to launch).
    """

    def __init__(self, scenario: Scenario, seed: int = 0, *, segments: list[Segment] | None = None,
                 armed_interval_s: tuple[float, float] | None = None, initial_yaw_rad: float | None = None) -> None:
        """``segments`` replaces the scripted ``[mission]`` timeline (an uploaded mission, see
        :mod:`sitl.autopilot.plan_flight`), ``armed_interval_s`` (arm, disarm) the one derived from
        it; ``initial_yaw_rad`` is the heading before the first horizontal motion (continuity when
        a new timeline takes over from a flown one)."""
        self.scenario = scenario
        self.seed = seed
        self._segments: list[Segment] = segments if segments is not None else build_timeline(scenario.mission)
        self._initial_yaw_rad = initial_yaw_rad
        self.duration_s = self._segments[-1].t_end_s
        self.phases: tuple[Phase, ...] = tuple(Phase(s.phase, s.t_start_s, s.t_end_s) for s in self._segments)
        self._phase_ends_s = np.array([p.t_end_s for p in self.phases])
        self.takeoff_s, self.touchdown_s = armed_interval_s if armed_interval_s is not None else self._armed_interval()

        t = np.arange(0.0, self.duration_s + TABLE_DT_S, TABLE_DT_S)
        raw = sample_timeline(self._segments, t)
        smooth = gaussian_filter1d(raw, POSITION_SIGMA_S / TABLE_DT_S, axis=0, mode="nearest")
        self._pos = CubicSpline(t, smooth, axis=0, bc_type="clamped")
        self._yaw = CubicSpline(t, self._yaw_table(t), bc_type="clamped")
        self._t_max = float(t[-1])
        ap = scenario.autopilot
        self._wobble = Wobble(ap.wobble_amplitude_deg, ap.wobble_frequency_hz, seed)
        self._fixed_wing = ap.vehicle_type == "fixed_wing"

    def _armed_interval(self) -> tuple[float, float]:
        first_leg = next((s for s in self._segments if s.leg is not None), None)
        takeoff = 0.0 if self.scenario.mission.start_alt_agl_m > 0 or first_leg is None else first_leg.t_start_s
        last = self._segments[-1]
        touchdown = last.t_start_s if last.phase == "landed" else float("inf")
        return takeoff, touchdown

    def _yaw_table(self, t: np.ndarray) -> np.ndarray:
        """Unwrapped yaw (rad) at table times: course where moving, interpolated elsewhere."""
        vel = self._pos(t, 1)
        speed = np.hypot(vel[:, 0], vel[:, 1])
        moving = speed > COURSE_MIN_SPEED_M_S
        initial = self._initial_yaw_rad
        if not moving.any():
            heading = np.radians(self.scenario.mission.survey.heading_deg) if initial is None else initial
            return np.full(len(t), heading)
        course = np.unwrap(np.arctan2(vel[moving, 1], vel[moving, 0]))
        t_known = t[moving]
        first = int(np.argmax(moving))
        if initial is not None and first > 0:  # hold the given heading until the first motion
            start = course[0] + (initial - course[0] + np.pi) % (2 * np.pi) - np.pi
            t_known, course = np.concatenate([[t[first - 1]], t_known]), np.concatenate([[start], course])
        yaw = np.interp(t, t_known, course)
        return gaussian_filter1d(yaw, YAW_SIGMA_S / TABLE_DT_S, mode="nearest")

    def phase_at(self, t_s: float) -> str:
        """Name of the mission phase at sim time ``t_s``."""
        return self.phases[int(self._phase_index(np.atleast_1d(t_s))[0])].name

    def _phase_index(self, t_s: np.ndarray) -> np.ndarray:
        """Index into :attr:`phases` for each time (the first phase that ends after it)."""
        return np.minimum(np.searchsorted(self._phase_ends_s, t_s, side="right"), len(self.phases) - 1)

    def phase_named(self, name: str) -> Phase:
        """The first phase called ``name``; ValueError listing the phases when there is none."""
        for phase in self.phases:
            if phase.name == name:
                return phase
        raise ValueError(f"no phase {name!r} in this mission; phases: {[p.name for p in self.phases]}")

    def armed_at(self, t_s: float) -> bool:
        return bool(self._armed(np.atleast_1d(t_s))[0])

    def _armed(self, t_s: np.ndarray) -> np.ndarray:
        return (t_s >= self.takeoff_s - ARMED_MARGIN_S) & (t_s <= self.touchdown_s + ARMED_MARGIN_S)

    def _rotation(self, t: np.ndarray, alt_rel_m: np.ndarray) -> Rotation:
        vel, acc, yaw = self._pos(t, 1), self._pos(t, 2), self._yaw(t)
        nominal = fixed_wing_attitude(vel, acc, yaw) if self._fixed_wing else multirotor_attitude(acc, yaw)
        fade = np.clip(alt_rel_m / WOBBLE_FULL_ALT_M, 0.0, 1.0)[:, None]
        return apply_body_offsets(nominal, self._wobble.angles_rad(t) * fade)

    def states_at(self, t_s: np.ndarray | list[float]) -> TrueStates:
        """True states at sim times ``t_s`` (seconds, shape (N,))."""
        t_req = np.atleast_1d(np.asarray(t_s, dtype=float))
        t = np.clip(t_req, 0.0, self._t_max)
        pos = self._pos(t)
        lat, lon, alt = pymap3d.ned2geodetic(
            pos[:, 0],
            pos[:, 1],
            pos[:, 2],
            self.scenario.origin.lat_deg,
            self.scenario.origin.lon_deg,
            self.scenario.origin.alt_amsl_m,
        )
        h = RATE_STEP_S
        n = len(t)
        t_before, t_after = np.clip(t - h, 0.0, self._t_max), np.clip(t + h, 0.0, self._t_max)
        t_all = np.concatenate([t, t_before, t_after])  # one batched evaluation for the rates
        rot_all = self._rotation(t_all, -self._pos(t_all)[:, 2])
        rot = rot_all[:n]
        rates = body_rates_frd_rad_s(rot_all[n : 2 * n], rot_all[2 * n :], np.maximum(t_after - t_before, h)[:, None])
        return TrueStates(
            t_s=t_req,
            pos_ned_m=pos,
            lat_deg=np.asarray(lat, dtype=float),
            lon_deg=np.asarray(lon, dtype=float),
            alt_amsl_m=np.asarray(alt, dtype=float),
            alt_rel_home_m=-pos[:, 2],
            vel_ned_m_s=self._pos(t, 1),
            acc_ned_m_s2=self._pos(t, 2),
            q_ned_frd=quaternion_wxyz(rot),
            rates_frd_rad_s=rates,
            phase=tuple(self.phases[i].name for i in self._phase_index(t_req)),
            armed=self._armed(t_req),
        )

    def state_at(self, t_s: float) -> TrueState:
        """The true state at sim time ``t_s`` (seconds since the stub started)."""
        return self.states_at([t_s])[0]
