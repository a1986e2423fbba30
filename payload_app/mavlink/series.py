"""A time-ordered ring of samples keyed by autopilot time, with bracketing lookup.

Samples older than ``history_ms`` behind the newest are trimmed. Appends must be strictly
newer than the newest sample; older ones are refused (the caller decides whether a large step
back means a reboot).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass


@dataclass(frozen=True)
class Bracket:
    """Where ``t_ms`` falls: samples ``i0`` and ``i1`` with ``frac`` in [0, 1] between them
    (``i0 == i1`` when ``t_ms`` lies outside the stored span; ``outside_ms`` > 0 then says how far)."""

    i0: int
    i1: int
    frac: float
    outside_ms: float
    """0 inside the span; > 0 after the newest sample; < 0 before the oldest."""
    age_ms: float
    """``t_ms`` minus the time of the newest sample at or before ``t_ms`` (or the oldest)."""


class TimeSeries:
    """Samples ``(t_ms, values)`` in increasing time, trimmed to ``history_ms``."""

    def __init__(self, name: str, history_ms: float) -> None:
        if history_ms <= 0:
            raise ValueError(f"history_ms must be > 0, got {history_ms}")
        self.name = name
        self.history_ms = history_ms
        self._t: list[float] = []
        self._v: list[tuple[float, ...]] = []
        self._start = 0

    def __len__(self) -> int:
        return len(self._t) - self._start

    @property
    def newest_ms(self) -> float | None:
        return self._t[-1] if len(self) else None

    @property
    def oldest_ms(self) -> float | None:
        return self._t[self._start] if len(self) else None

    def clear(self) -> None:
        self._t, self._v, self._start = [], [], 0

    def append(self, t_ms: float, values: tuple[float, ...]) -> bool:
        """Add a sample; False (and nothing stored) unless ``t_ms`` is newer than the newest."""
        if len(self) and t_ms <= self._t[-1]:
            return False
        self._t.append(float(t_ms))
        self._v.append(values)
        horizon = t_ms - self.history_ms
        while self._start < len(self._t) - 1 and self._t[self._start] < horizon:
            self._start += 1
        if self._start > 1024 and self._start * 2 > len(self._t):
            del self._t[: self._start]
            del self._v[: self._start]
            self._start = 0
        return True

    def time(self, i: int) -> float:
        return self._t[i]

    def value(self, i: int) -> tuple[float, ...]:
        return self._v[i]

    def bracket(self, t_ms: float) -> Bracket:
        """Locate ``t_ms``; the series must not be empty."""
        if not len(self):
            raise IndexError(f"{self.name}: empty series")
        first, last = self._start, len(self._t) - 1
        if t_ms >= self._t[last]:
            return Bracket(last, last, 0.0, t_ms - self._t[last], t_ms - self._t[last])
        if t_ms < self._t[first]:
            return Bracket(first, first, 0.0, t_ms - self._t[first], self._t[first] - t_ms)
        i1 = bisect.bisect_right(self._t, t_ms, lo=first, hi=last + 1)
        i0 = i1 - 1
        t0, t1 = self._t[i0], self._t[i1]
        return Bracket(i0, i1, (t_ms - t0) / (t1 - t0), 0.0, t_ms - t0)
