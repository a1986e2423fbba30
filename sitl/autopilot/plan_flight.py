"""An uploaded mission as a flown timeline: mission items -> legs, holds and timed mission events.

:func:`compile_plan` turns the items from ``start_seq`` on into the same :class:`Segment` timeline
the scripted survey uses (:mod:`sitl.autopilot.mission_plan`), so :class:`~sitl.autopilot.
trajectory.Trajectory` flies it with the same smoothing, attitude laws, wobble and noise. How
items are flown (a multirotor as ArduPilot and PX4 fly them):

* NAV_TAKEOFF climbs vertically to its altitude (done at once when already that high);
* consecutive NAV_WAYPOINTs without a hold time are flown as one polyline without stopping, split
  into separate legs (stop, dwell ``hover_s``, go) where the course turns by more than
  ``MAX_SMOOTH_TURN_DEG``; a waypoint is *reached* when the vehicle comes within its acceptance
  radius (param2; 0: ``wp_radius_m``), a hold time (param1) counts after arrival;
* NAV_LOITER_TIME flies to its position (0/0: where it is) and holds ``param1`` seconds;
* NAV_RETURN_TO_LAUNCH climbs to the return altitude if lower, flies above home and lands;
  NAV_LAND flies to its position (0/0: where it is) and descends; after touchdown the vehicle
  disarms and the rest of the mission is not flown;
* DO_CHANGE_SPEED sets the speed of the following legs (param1 0/1 horizontal, 2 climb,
  3 descent; param2 m/s, -1 no change);
* every other DO item runs when the navigation item before it completes (at mission start for DO
  items before the first navigation item), as in ArduPilot's mission engine.

Positions are local NED metres about home (``origin``), times sim seconds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pymap3d

from payload_app.missions.items import ABSOLUTE_FRAMES, MavCmd, MissionItem
from sitl.autopilot.mission_plan import SETTLE_S, Leg, Segment
from sitl.scenario import MissionSettings, OriginSettings

MAX_SMOOTH_TURN_DEG = 45.0
"""Sharper course changes at a waypoint are flown as stop-and-turn."""
DEFAULT_WP_RADIUS_M = 2.0
_TIME_STEP_S = 0.01

EventKind = Literal["current", "reached", "action"]


@dataclass(frozen=True)
class FlightSettings:
    """Speeds (m/s), acceleration (m/s^2), dwell at stops (s) and default acceptance radius (m)."""

    cruise_speed_m_s: float
    climb_rate_m_s: float
    descent_rate_m_s: float
    acceleration_m_s2: float
    hover_s: float
    rtl_alt_agl_m: float | None
    wp_radius_m: float = DEFAULT_WP_RADIUS_M

    @classmethod
    def of(cls, mission: MissionSettings) -> FlightSettings:
        return cls(mission.transit_speed_m_s, mission.climb_rate_m_s, mission.descent_rate_m_s,
                   mission.acceleration_m_s2, mission.hover_s, mission.rtl_alt_agl_m)


@dataclass(frozen=True)
class MissionEvent:
    """At sim time ``t_s``: item ``seq`` becomes current, is reached, or (a DO item) runs."""

    t_s: float
    kind: EventKind
    seq: int
    item: MissionItem


@dataclass(frozen=True, eq=False)
class FlightPlan:
    """The timeline (segments cover [0, end]; before ``t_start_s`` a hold where the vehicle was)."""

    segments: list[Segment]
    events: tuple[MissionEvent, ...]
    t_start_s: float
    touchdown_s: float
    """When it lands (inf: it ends in the air, holding at the last position)."""


def item_position_ned_m(item: MissionItem, origin: OriginSettings, here_ned_m: np.ndarray) -> np.ndarray:
    """The item's target in local NED (0/0 lat/lon: the current horizontal position)."""
    if item.has_position:
        n, e, _ = pymap3d.geodetic2ned(item.lat_deg, item.lon_deg, origin.alt_amsl_m,
                                       origin.lat_deg, origin.lon_deg, origin.alt_amsl_m)
    else:
        n, e = here_ned_m[0], here_ned_m[1]
    alt_rel = item.z - origin.alt_amsl_m if item.frame in ABSOLUTE_FRAMES else item.z
    return np.array([float(n), float(e), -float(alt_rel)])


def _turn_deg(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    u, v = b - a, c - b
    nu, nv = np.linalg.norm(u), np.linalg.norm(v)
    if nu < 1e-6 or nv < 1e-6:
        return 0.0
    return math.degrees(math.acos(float(np.clip(np.dot(u, v) / (nu * nv), -1.0, 1.0))))


def _time_at_distance(leg: Leg, distance_m: float) -> float:
    """First time after the leg's start at which it has flown ``distance_m``."""
    t = np.arange(0.0, leg.duration_s + _TIME_STEP_S, _TIME_STEP_S)
    d = leg.distance_m(t)
    return float(t[min(int(np.searchsorted(d, distance_m - 1e-9)), len(t) - 1)])


class _Builder:
    def __init__(self, t_start_s: float, start_ned_m: np.ndarray, settings: FlightSettings) -> None:
        self.s = settings
        self.t = t_start_s
        self.here = np.asarray(start_ned_m, dtype=float)
        self.speed = settings.cruise_speed_m_s
        self.climb, self.descent = settings.climb_rate_m_s, settings.descent_rate_m_s
        self.segments: list[Segment] = [Segment("hover" if self.here[2] < -0.5 else "ground", 0.0, t_start_s,
                                                hold_ned_m=self._tuple())] if t_start_s > 0 else []
        self.events: list[MissionEvent] = []
        self.moved = False

    def _tuple(self) -> tuple[float, float, float]:
        return (float(self.here[0]), float(self.here[1]), float(self.here[2]))

    def dwell_before_leg(self) -> None:
        if self.moved and self.s.hover_s > 0:
            self.hold("hover", self.s.hover_s)

    def leg(self, phase: str, points: np.ndarray, speed: float) -> Leg | None:
        """Fly ``points`` (K, 3) from here; returns the leg (None when it has no length)."""
        leg = Leg(phase, np.vstack([self.here, points]), speed, self.s.acceleration_m_s2)
        if leg.length_m < 1e-6:
            return None
        self.dwell_before_leg()
        self.segments.append(Segment(phase, self.t, self.t + leg.duration_s, leg=leg))
        self.t += leg.duration_s
        self.here = leg.points_ned_m[-1].copy()
        self.moved = True
        return leg

    def hold(self, phase: str, seconds: float) -> None:
        if seconds > 0:
            self.segments.append(Segment(phase, self.t, self.t + seconds, hold_ned_m=self._tuple()))
            self.t += seconds

    def event(self, t_s: float, kind: EventKind, item: MissionItem) -> None:
        self.events.append(MissionEvent(t_s, kind, item.seq, item))


def _fly_waypoints(b: _Builder, run: list[tuple[MissionItem, np.ndarray]]) -> list[float]:
    """Fly a run of pass-through waypoints; returns each one's reached time."""
    reached: list[float] = []
    start = 0
    while start < len(run):
        end = start  # the leg goes through run[start..end]
        while end + 1 < len(run):
            prev = b.here if end == start else run[end - 1][1]
            if _turn_deg(prev, run[end][1], run[end + 1][1]) > MAX_SMOOTH_TURN_DEG:
                break
            end += 1
        points = np.vstack([p for _, p in run[start:end + 1]])
        t0 = b.t
        leg = b.leg("waypoint", points, b.speed)
        if leg is None:
            reached += [b.t] * (end - start + 1)
        else:
            leg_start = b.segments[-1].t_start_s
            cum = leg.cumulative_m[1:]
            for k, (item, _) in enumerate(run[start:end + 1]):
                radius = item.param2 if item.param2 > 0 else b.s.wp_radius_m
                target = cum[k] if k < end - start else leg.length_m
                reached.append(max(t0, leg_start + _time_at_distance(leg, max(0.0, target - radius))))
        start = end + 1
    return reached


def compile_plan(items: Sequence[MissionItem], start_seq: int, origin: OriginSettings, start_ned_m: np.ndarray,
                 t_start_s: float, settings: FlightSettings) -> FlightPlan:
    """The flight of ``items[start_seq:]`` starting at sim time ``t_start_s`` from ``start_ned_m``."""
    b = _Builder(t_start_s, start_ned_m, settings)
    touchdown = math.inf
    last_done = t_start_s  # when the previous navigation item completed (DO items run then)
    run: list[tuple[MissionItem, np.ndarray]] = []

    def complete(item: MissionItem, t_s: float) -> None:
        nonlocal last_done
        b.event(t_s, "reached", item)
        last_done = t_s

    def flush() -> None:
        if not run:
            return
        times = _fly_waypoints(b, run)
        for (item, _), t_s in zip(run, times, strict=True):
            complete(item, t_s)
            for do in run_do.pop(item.seq, []):
                b.event(t_s, "action", do)
                apply_speed(do)
        run.clear()

    run_do: dict[int, list[MissionItem]] = {}

    def apply_speed(item: MissionItem) -> None:
        if item.command == MavCmd.DO_CHANGE_SPEED and item.param2 > 0:
            kind = int(item.param1)
            if kind == 2:
                b.climb = item.param2
            elif kind == 3:
                b.descent = item.param2
            else:
                b.speed = item.param2

    for item in items[start_seq:]:
        if item.is_nav:  # the first is current at the start, the others once their predecessor is reached
            b.event(t_start_s, "current", item)
        if not item.is_nav:
            if item.command == MavCmd.DO_CHANGE_SPEED and run:
                flush()  # a new speed: the legs so far keep the old one
            if run:
                run_do.setdefault(run[-1][0].seq, []).append(item)
            else:
                b.event(last_done, "action", item)
                apply_speed(item)
            continue
        cmd = item.command
        if cmd == MavCmd.NAV_WAYPOINT and item.param1 <= 0:
            target = item_position_ned_m(item, origin, run[-1][1] if run else b.here)
            run.append((item, target))
            continue
        flush()
        if cmd in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME):
            target = item_position_ned_m(item, origin, b.here)
            b.leg("waypoint", target[None, :], b.speed)
            b.hold("loiter" if cmd == MavCmd.NAV_LOITER_TIME else "hover", max(0.0, item.param1))
            complete(item, b.t)
        elif cmd == MavCmd.NAV_TAKEOFF:
            alt = item_position_ned_m(item, origin, b.here)[2]
            if alt < b.here[2]:  # higher (down is negative)
                b.leg("climb", np.array([[b.here[0], b.here[1], alt]]), b.climb)
            complete(item, b.t)
        elif cmd == MavCmd.NAV_RETURN_TO_LAUNCH:
            rtl_alt = settings.rtl_alt_agl_m if settings.rtl_alt_agl_m is not None else -b.here[2]
            alt = -max(rtl_alt, -b.here[2])
            if alt < b.here[2]:
                b.leg("climb", np.array([[b.here[0], b.here[1], alt]]), b.climb)
            b.leg("return", np.array([[0.0, 0.0, b.here[2]]]), b.speed)
            b.leg("descend", np.zeros((1, 3)), b.descent)
            touchdown = b.t
            complete(item, b.t)
            break
        elif cmd == MavCmd.NAV_LAND:
            target = item_position_ned_m(item, origin, b.here)
            b.leg("waypoint", np.array([[target[0], target[1], b.here[2]]]), b.speed)
            b.leg("descend", np.array([[target[0], target[1], 0.0]]), b.descent)
            touchdown = b.t
            complete(item, b.t)
            break
    flush()
    b.events = _time_current_events(b.events)
    final = "landed" if math.isfinite(touchdown) else "hover"
    b.segments.append(Segment(final, b.t, b.t + SETTLE_S, hold_ned_m=b._tuple()))
    events = tuple(sorted(b.events, key=lambda e: (e.t_s, e.seq, e.kind != "reached")))
    return FlightPlan(b.segments, events, t_start_s, touchdown)


def _time_current_events(events: list[MissionEvent]) -> list[MissionEvent]:
    """Each navigation item becomes current when the one before it is reached."""
    out: list[MissionEvent] = []
    reached_at = {e.seq: e.t_s for e in events if e.kind == "reached"}
    nav_seqs = sorted({e.seq for e in events if e.kind in ("current", "reached")})
    for e in events:
        if e.kind != "current":
            out.append(e)
            continue
        i = nav_seqs.index(e.seq)
        if i == 0:
            out.append(e)
            continue
        last_reached = reached_at.get(nav_seqs[i - 1])
        if last_reached is not None:
            out.append(MissionEvent(last_reached, "current", e.seq, e.item))
    return out
