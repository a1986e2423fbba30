"""The mission as a timeline of legs: lawnmower geometry and standstill-to-standstill motion.

Everything here is in the local NED frame about home (metres, down negative above ground) and
in sim time (seconds since the stub started). The raw path has corners and steps in curvature;
:mod:`sitl.autopilot.trajectory` smooths it into the flown trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitl.scenario import MissionSettings, SurveySettings

TURN_POINTS = 61
"""Points per half-circle lane-end turn (3 degrees apart)."""
SETTLE_S = 5.0
"""Shortest final hold, long enough for the trajectory's smoothing to settle."""


@dataclass(frozen=True, eq=False)
class Leg:
    """A polyline flown from standstill to standstill with a trapezoidal speed profile.

    ``points_ned_m`` has shape (K, 3), K >= 2; ``speed_m_s`` is the cruise ground speed and
    ``acceleration_m_s2`` the magnitude used to speed up and slow down.
    """

    phase: str
    points_ned_m: np.ndarray
    speed_m_s: float
    acceleration_m_s2: float

    @property
    def cumulative_m(self) -> np.ndarray:
        """Arc length at each point, shape (K,)."""
        steps = np.linalg.norm(np.diff(self.points_ned_m, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(steps)])

    @property
    def length_m(self) -> float:
        return float(self.cumulative_m[-1])

    @property
    def duration_s(self) -> float:
        t_acc_s, t_cruise_s, _ = self._profile()
        return 2.0 * t_acc_s + t_cruise_s

    def _profile(self) -> tuple[float, float, float]:
        """(time to reach the peak speed, time at the peak speed, peak speed)."""
        a, v, length = self.acceleration_m_s2, self.speed_m_s, self.length_m
        if v * v / a >= length:  # never reaches cruise speed: triangular profile
            v = float(np.sqrt(length * a))
            return v / a, 0.0, v
        return v / a, (length - v * v / a) / v, v

    def distance_m(self, t_s: np.ndarray) -> np.ndarray:
        """Distance flown along the leg ``t_s`` seconds after its start, shape of ``t_s``."""
        t_acc, t_cruise, v = self._profile()
        a, length = self.acceleration_m_s2, self.length_m
        total = 2.0 * t_acc + t_cruise
        t = np.clip(t_s, 0.0, total)
        d_acc = 0.5 * a * t_acc**2
        return np.where(
            t < t_acc,
            0.5 * a * t**2,
            np.where(t < t_acc + t_cruise, d_acc + v * (t - t_acc), length - 0.5 * a * (total - t) ** 2),
        )

    def position_ned_m(self, t_s: np.ndarray) -> np.ndarray:
        """Position ``t_s`` seconds after the leg's start, shape (N, 3)."""
        s = self.distance_m(t_s)
        cum = self.cumulative_m
        return np.column_stack([np.interp(s, cum, self.points_ned_m[:, k]) for k in range(3)])


@dataclass(frozen=True, eq=False)
class Segment:
    """One piece of the timeline: a leg in flight, or a hold at ``hold_ned_m`` when ``leg`` is None."""

    phase: str
    t_start_s: float
    t_end_s: float
    leg: Leg | None = None
    hold_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


def lawnmower_ned_m(survey: SurveySettings) -> np.ndarray:
    """The survey polyline, shape (K, 3): lanes along ``heading_deg`` joined by half circles."""
    heading = np.radians(survey.heading_deg)
    along = np.array([np.cos(heading), np.sin(heading)])
    right = np.array([-np.sin(heading), np.cos(heading)])
    centre = np.array([survey.centre_north_m, survey.centre_east_m])
    n = survey.lane_count
    offsets = (np.arange(n) - (n - 1) / 2.0) * survey.lane_spacing_m
    half = survey.length_m / 2.0
    points: list[np.ndarray] = []
    for i, offset in enumerate(offsets):
        sign = 1.0 if i % 2 == 0 else -1.0
        start = centre + offset * right - sign * half * along
        end = centre + offset * right + sign * half * along
        if i > 0:  # half circle from the previous lane's end to this lane's start
            prev_end = points[-1]
            mid = (prev_end + start) / 2.0
            radius = survey.lane_spacing_m / 2.0
            e_a = (prev_end - mid) / radius
            outward = -sign * along  # direction the previous lane ran: the turn bulges that way
            alpha = np.linspace(0.0, np.pi, TURN_POINTS)[1:-1]
            arc = mid + radius * (np.cos(alpha)[:, None] * e_a + np.sin(alpha)[:, None] * outward)
            points.extend(arc)
        points.extend([start, end])
    xy = np.asarray(points)
    return np.column_stack([xy, np.full(len(xy), -survey.alt_agl_m)])


def _line(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.vstack([a, b])


def plan_legs(mission: MissionSettings) -> list[Leg]:
    """The legs of the mission in flight order (climb, transit, survey, return, descend)."""
    acc = mission.acceleration_m_s2
    survey = lawnmower_ned_m(mission.survey)
    start = np.array([0.0, 0.0, -mission.start_alt_agl_m])
    legs: list[Leg] = []
    here = start
    if mission.start_alt_agl_m < mission.takeoff_alt_agl_m:
        top = np.array([0.0, 0.0, -mission.takeoff_alt_agl_m])
        legs.append(Leg("climb", _line(here, top), mission.climb_rate_m_s, acc))
        here = top
    legs.append(Leg("transit", _line(here, survey[0]), mission.transit_speed_m_s, acc))
    legs.append(Leg("survey", survey, mission.survey.ground_speed_m_s, acc))
    if mission.return_to_launch:
        rtl_alt = mission.rtl_alt_agl_m if mission.rtl_alt_agl_m is not None else mission.survey.alt_agl_m
        above_home = np.array([0.0, 0.0, -rtl_alt])
        legs.append(Leg("return", _line(survey[-1], above_home), mission.transit_speed_m_s, acc))
        legs.append(Leg("descend", _line(above_home, np.zeros(3)), mission.descent_rate_m_s, acc))
    return [leg for leg in legs if leg.length_m > 1e-6]


def build_timeline(mission: MissionSettings) -> list[Segment]:
    """Segments covering [0, end] of sim time: ground, legs with hovers between, landed."""
    segments: list[Segment] = []
    t = 0.0
    if mission.start_alt_agl_m == 0.0 and mission.ground_s > 0:
        segments.append(Segment("ground", t, t + mission.ground_s))
        t += mission.ground_s
    legs = plan_legs(mission)
    for i, leg in enumerate(legs):
        segments.append(Segment(leg.phase, t, t + leg.duration_s, leg=leg))
        t += leg.duration_s
        end = tuple(float(x) for x in leg.points_ned_m[-1])
        if i + 1 < len(legs) and mission.hover_s > 0:
            segments.append(Segment("hover", t, t + mission.hover_s, hold_ned_m=end))  # type: ignore[arg-type]
            t += mission.hover_s
    landed = legs[-1].points_ned_m[-1] if legs else np.zeros(3)
    final_phase = "landed" if abs(landed[2]) < 1e-6 else "hover"
    segments.append(
        Segment(final_phase, t, t + max(mission.ground_s, SETTLE_S), hold_ned_m=tuple(float(x) for x in landed))  # type: ignore[arg-type]
    )
    return segments


def sample_timeline(segments: list[Segment], t_s: np.ndarray) -> np.ndarray:
    """Raw (unsmoothed) positions at sim times ``t_s`` (shape (N,)), shape (N, 3); clamped at the ends."""
    t = np.clip(t_s, segments[0].t_start_s, segments[-1].t_end_s)
    out = np.empty((len(t), 3))
    for i, seg in enumerate(segments):
        last = i == len(segments) - 1
        mask = (t >= seg.t_start_s) & ((t <= seg.t_end_s) if last else (t < seg.t_end_s))
        if not mask.any():
            continue
        if seg.leg is None:
            out[mask] = seg.hold_ned_m
        else:
            out[mask] = seg.leg.position_ned_m(t[mask] - seg.t_start_s)
    return out
