"""Detection state machine: OFF, WARMING, ACTIVE, DEGRADED.

The operator (MAV_CMD_USER_1 or parameter DET_ENABLE) only says on or off; the rest follows from
what the detector and its inputs report::

    off ──request on──▶ warming ──model warm──▶ active ◀──inputs back──▶ degraded
     ▲                                                                   (sensor or telemetry missing)
     └──────────────── request off (from any state) ──────────────────────┘
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum


class DetectionState(Enum):
    OFF = "off"
    WARMING = "warming"
    ACTIVE = "active"
    DEGRADED = "degraded"


@dataclass(frozen=True)
class StateChange:
    """One transition and why it happened (``missing``: inputs absent when DEGRADED)."""

    old: DetectionState
    new: DetectionState
    missing: tuple[str, ...] = ()

    def describe(self) -> str:
        if self.new is DetectionState.DEGRADED:
            return f"Detection degraded: no {', '.join(self.missing) or 'input'}"
        return f"Detection {self.new.value}"


def next_state(enabled: bool, ready: bool, missing: Sequence[str]) -> DetectionState:
    """The state implied by the operator's request and the detector's condition."""
    if not enabled:
        return DetectionState.OFF
    if not ready:
        return DetectionState.WARMING
    return DetectionState.DEGRADED if missing else DetectionState.ACTIVE


class DetectionStateMachine:
    """Holds the state; :meth:`update` re-evaluates it and calls ``on_change`` for each transition."""

    def __init__(self, on_change: Callable[[StateChange], None] | None = None, *, enabled: bool = False) -> None:
        self.enabled = enabled
        self.state = DetectionState.OFF
        self.missing: tuple[str, ...] = ()
        self._on_change = on_change

    def request(self, enabled: bool) -> None:
        self.enabled = bool(enabled)

    def update(self, *, ready: bool, missing: Sequence[str]) -> DetectionState:
        new = next_state(self.enabled, ready, missing)
        missing_t = tuple(missing) if new is DetectionState.DEGRADED else ()
        if new is not self.state or missing_t != self.missing:
            change = StateChange(self.state, new, missing_t)
            self.state, self.missing = new, missing_t
            if self._on_change is not None:
                self._on_change(change)
        return self.state

    @property
    def running(self) -> bool:
        """True while detections flow (ACTIVE or DEGRADED)."""
        return self.state in (DetectionState.ACTIVE, DetectionState.DEGRADED)
