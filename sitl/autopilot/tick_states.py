"""The autopilot's sampling tick: true states on a fixed grid, computed a batch at a time.

A flight controller samples its estimator on its own tick and stamps each message with the
time of the sample it carries, a little before the message leaves. The stub does the same: its
streams and its truth log take the state of the latest tick at or before now (``tick_s``), and
stamp that tick's time. The states of ``batch`` ticks come from one vectorised trajectory
evaluation: one evaluation of a single time costs about as much as one of a hundred (the work is
per call, not per time), and the stub needs a state about a hundred times a second.

A batch never spans a change of the flight path: it ends where a new trajectory takes over
(``next_take_over_after``), and a change made after it was computed (``revision``) discards it.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from sitl.autopilot.trajectory import TrueState, TrueStates


class TickedPath(Protocol):
    """What the ticks need of :class:`~sitl.autopilot.flight_path.FlightPath`."""

    revision: int

    def states_at(self, t_s: np.ndarray | list[float]) -> TrueStates: ...

    def next_take_over_after(self, t_s: float) -> float: ...


class TickStates:
    """``at_or_before(t_s)``: the true state of the latest tick at or before sim time ``t_s``."""

    def __init__(self, path: TickedPath, tick_s: float = 0.002, batch: int = 100) -> None:
        if tick_s <= 0 or batch < 1:
            raise ValueError(f"need tick_s > 0 and batch >= 1, got {tick_s} and {batch}")
        self.path = path
        self.tick_s = tick_s
        self.batch = batch
        self.evaluations = 0
        """Vectorised trajectory evaluations made (one per batch)."""
        self._first = 0
        self._states: TrueStates | None = None
        self._revision = -1

    def tick_of(self, t_s: float) -> int:
        """Index of the latest tick at or before ``t_s`` (tick k is at ``k * tick_s``)."""
        return math.floor(t_s / self.tick_s + 1e-9)

    def at_or_before(self, t_s: float) -> TrueState:
        """The state of tick :meth:`tick_of` (``t_s`` of the state is that tick's time)."""
        k = self.tick_of(t_s)
        states = self._states
        if (states is None or self._revision != self.path.revision or not self._first <= k < self._first + len(states)):
            self._revision = self.path.revision  # read before the evaluation: a change during it discards it
            t_k = k * self.tick_s
            end = self.path.next_take_over_after(t_k)
            n = self.batch if math.isinf(end) else max(1, min(self.batch, math.ceil((end - t_k) / self.tick_s - 1e-9)))
            states = self.path.states_at((k + np.arange(n)) * self.tick_s)
            self._states, self._first = states, k
            self.evaluations += 1
        return states[k - self._first]
