"""The cadence of a periodic trigger line, learnt from its edges, to predict the next edge.

The simulated rig renders a frame set ahead of its trigger (:mod:`sitl.cameras.rig`), so it must
know when the next edge will come. A payload triggering by time keeps a fixed cadence; each edge
reaches the rig that schedule plus a delay of zero or more (the sender's wake-up, the socket).
So the period is the median interval of the last edges, and the phase is fixed by the
least-delayed edge: ``next = min_i(edge_i + (n - i) * period)``, which a late edge cannot move.
The line counts as periodic while most intervals (at least half) are within a tolerance of that
median: one late edge spoils two intervals, not the cadence. A line that is not periodic
(distance or command triggering, a change of rate) gives no prediction until it settles again.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class TriggerCadence:
    """Predicts the next edge of a periodic trigger line (host-clock ns) from the last ``edges``.

    The line counts as periodic while at least half of the intervals are within ``tolerance``
    (a fraction) of their median.
    """

    def __init__(self, edges: int = 8, tolerance: float = 0.1) -> None:
        if edges < 4:
            raise ValueError(f"need at least 4 edges to see a cadence, got {edges}")
        self.tolerance = tolerance
        self._edges: deque[int] = deque(maxlen=edges)

    def observe(self, t_edge_ns: int) -> None:
        """An edge received at ``t_edge_ns`` (edges must come in time order)."""
        self._edges.append(int(t_edge_ns))

    @property
    def period_ns(self) -> float | None:
        """Median interval of the last edges while the line is periodic, else None."""
        if len(self._edges) < self._edges.maxlen:  # type: ignore[operator]
            return None
        intervals = np.diff(np.asarray(self._edges, np.int64)).astype(np.float64)
        period = float(np.median(intervals))
        if period <= 0 or 2 * int(np.sum(np.abs(intervals - period) <= self.tolerance * period)) < len(intervals):
            return None
        return period

    def next_edge_ns(self) -> int | None:
        """When the next edge is due (its least delay), or None while the line is not periodic."""
        period = self.period_ns
        if period is None:
            return None
        n = len(self._edges)
        return int(min(edge + (n - i) * period for i, edge in enumerate(self._edges)))
