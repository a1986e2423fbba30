"""The stub's true flight as a sequence of trajectories: a new one takes over at a sim time.

The scripted survey is one :class:`~sitl.autopilot.trajectory.Trajectory` for the whole run. A
mission flown from the mission protocol replaces the flight from the instant it starts (and an
arm, a disarm or a new start replaces it again); states before that instant still come from the
trajectory that was flown then. Readers (the stub's loop, the world's cameras in other threads)
see one consistent list: it is replaced, never changed in place.
"""

from __future__ import annotations

import math

import numpy as np

from sitl.autopilot.mission_plan import Segment
from sitl.autopilot.trajectory import Phase, Trajectory, TrueState, TrueStates
from sitl.scenario import Scenario


class FlightPath:
    """``state_at(t_s)`` of whichever trajectory flies at ``t_s`` (the Trajectory interface)."""

    def __init__(self, first: Trajectory) -> None:
        self._pieces: tuple[tuple[float, Trajectory], ...] = ((-math.inf, first),)
        self.revision = 0
        """Counts :meth:`take_over` calls: a state of the future computed before a change is stale."""

    @property
    def current(self) -> Trajectory:
        return self._pieces[-1][1]

    def take_over(self, t_from_s: float, trajectory: Trajectory) -> None:
        """From ``t_from_s`` on the vehicle flies ``trajectory`` (later pieces are dropped)."""
        kept = tuple(p for p in self._pieces if p[0] < t_from_s)
        self._pieces = (*kept, (t_from_s, trajectory))
        self.revision += 1

    def _at(self, t_s: float) -> Trajectory:
        pieces = self._pieces
        for t_from, trajectory in reversed(pieces):
            if t_s >= t_from:
                return trajectory
        return pieces[0][1]

    def state_at(self, t_s: float) -> TrueState:
        return self._at(t_s).state_at(t_s)

    def next_take_over_after(self, t_s: float) -> float:
        """Sim time at which the next trajectory after ``t_s`` takes over (inf: none planned), so
        that states of times before it come from one trajectory."""
        return min((t_from for t_from, _ in self._pieces if t_from > t_s), default=math.inf)

    def states_at(self, t_s: np.ndarray | list[float]) -> TrueStates:
        """Vectorised states when all times fall in one piece (else the latest piece's view)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        return self._at(float(t.min())).states_at(t) if len(t) else self.current.states_at(t)

    def armed_at(self, t_s: float) -> bool:
        return self._at(t_s).armed_at(t_s)

    def phase_at(self, t_s: float) -> str:
        return self._at(t_s).phase_at(t_s)

    def phase_named(self, name: str) -> Phase:
        return self.current.phase_named(name)

    @property
    def phases(self) -> tuple[Phase, ...]:
        return self.current.phases

    @property
    def duration_s(self) -> float:
        return self.current.duration_s

    @property
    def takeoff_s(self) -> float:
        return self.current.takeoff_s

    @property
    def touchdown_s(self) -> float:
        return self.current.touchdown_s

    @property
    def scenario(self) -> Scenario:
        return self.current.scenario


def holding(scenario: Scenario, seed: int, at_ned_m: tuple[float, float, float], *, armed_from_s: float | None,
            yaw_rad: float | None = None) -> Trajectory:
    """A vehicle that stays at ``at_ned_m`` (armed from ``armed_from_s``, None: disarmed)."""
    phase = "hover" if at_ned_m[2] < -0.5 else "ground"
    armed = (armed_from_s, math.inf) if armed_from_s is not None else (math.inf, math.inf)
    return Trajectory(scenario, seed, segments=[Segment(phase, 0.0, 5.0, hold_ned_m=at_ned_m)],
                      armed_interval_s=armed, initial_yaw_rad=yaw_rad)
