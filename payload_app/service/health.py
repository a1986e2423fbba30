"""Per-stage liveness: the watchdog is fed only while every stage makes progress.

Each stage calls :meth:`HealthMonitor.beat` when it completes a unit of work (a frame set
captured, a detector call, a report sent). A stage that has not beaten within its own
``max_silence_s`` is *stalled*; while any stage is stalled :meth:`healthy` is false and the
payload service stops sending ``WATCHDOG=1``, so systemd restarts a hung service. Stages can be
paused (detection switched off) without counting as stalled.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class StageStatus:
    name: str
    beats: int
    silence_s: float
    max_silence_s: float
    paused: bool
    note: str

    @property
    def stalled(self) -> bool:
        return not self.paused and self.silence_s > self.max_silence_s


@dataclass
class _Stage:
    max_silence_s: float
    last_ns: int
    beats: int = 0
    paused: bool = False
    note: str = ""


class HealthMonitor:
    """Thread-safe: capture threads, the detector worker and the event loop all beat."""

    def __init__(self, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self._clock_ns = clock_ns
        self._lock = threading.Lock()
        self._stages: dict[str, _Stage] = {}

    def register(self, name: str, max_silence_s: float) -> None:
        with self._lock:
            self._stages[name] = _Stage(max_silence_s, self._clock_ns())

    def beat(self, name: str, note: str = "") -> None:
        with self._lock:
            st = self._stages[name]
            st.beats += 1
            st.last_ns = self._clock_ns()
            st.note = note or st.note

    def pause(self, name: str, paused: bool = True) -> None:
        """Paused stages are not expected to progress (e.g. detection off)."""
        with self._lock:
            st = self._stages[name]
            st.paused = paused
            st.last_ns = self._clock_ns()

    def snapshot(self) -> list[StageStatus]:
        now = self._clock_ns()
        with self._lock:
            return [
                StageStatus(name, st.beats, (now - st.last_ns) / 1e9, st.max_silence_s, st.paused, st.note)
                for name, st in self._stages.items()
            ]

    def stalled(self) -> list[StageStatus]:
        return [s for s in self.snapshot() if s.stalled]

    def healthy(self) -> bool:
        return not self.stalled()
