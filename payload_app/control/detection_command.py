"""Detection on/off and profile selection (MAV_CMD_USER_1 and parameter DET_ENABLE).

Switching on answers IN_PROGRESS while the model warms up and sends the final COMMAND_ACK
(ACCEPTED, or FAILED after ``warmup_timeout_s``) once the state machine leaves WARMING. Every
state change is announced by STATUSTEXT (through the rate-limited outbox). ``DET_ENABLE`` and
the command stay consistent: each sets the other.

MAV_CMD_USER_1 on the supervisor: ``param1`` 0 = detection off, 1 = on, 2 = select profile
``param2`` (0-based index into :meth:`DetectionSwitchProtocol.profiles`). Other params are ignored.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

from payload_app.control.commands import CommandReply, CommandRequest, MavResult, denied, whole
from payload_app.control.detection_state import DetectionState, DetectionStateMachine, StateChange
from payload_app.control.parameters import ParameterTable
from payload_app.control.protocols import DetectionSwitchProtocol
from payload_app.control.statustext import SEVERITY_INFO, SEVERITY_WARNING, StatusTextOutbox

log = logging.getLogger(__name__)

PARAM_ENABLE = "DET_ENABLE"


@dataclass(frozen=True)
class FinalAck:
    """A COMMAND_ACK owed to ``request`` after an earlier IN_PROGRESS."""

    request: CommandRequest
    result: MavResult


class DetectionCommand:
    """Keeps the detector, the DET_ENABLE parameter and the state machine in step."""

    def __init__(
        self, detector: DetectionSwitchProtocol, params: ParameterTable, outbox: StatusTextOutbox, *,
        warmup_timeout_s: float = 120.0, clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._detector = detector
        self._params = params
        self._outbox = outbox
        self._warmup_timeout_s = warmup_timeout_s
        self._clock = clock
        self._pending: list[tuple[CommandRequest, float]] = []
        self.machine = DetectionStateMachine(self._announce, enabled=bool(params.get(PARAM_ENABLE)))
        params.on_change(self._on_param)
        self._detector.set_detection_enabled(self.machine.enabled)

    @property
    def state(self) -> DetectionState:
        return self.machine.state

    def _announce(self, change: StateChange) -> None:
        severity = SEVERITY_WARNING if change.new is DetectionState.DEGRADED else SEVERITY_INFO
        self._outbox.post(change.describe(), severity)
        log.info("%s (was %s)", change.describe(), change.old.value)

    def _on_param(self, name: str, value: float) -> None:
        if name == PARAM_ENABLE and bool(value) != self.machine.enabled:
            self._switch(bool(value))

    def _switch(self, enabled: bool) -> None:
        self.machine.request(enabled)
        self._detector.set_detection_enabled(enabled)
        self._evaluate()

    def _evaluate(self) -> None:
        self.machine.update(ready=self._detector.detector_ready(), missing=tuple(self._detector.missing_inputs()))

    def handle_user_1(self, req: CommandRequest) -> CommandReply:
        action = whole(req, 1, "action (0 off, 1 on, 2 select profile)", 0, 2)
        if action == 2:
            return self._select_profile(req)
        enabled = action == 1
        if enabled != self.machine.enabled:
            self._params.set(PARAM_ENABLE, float(enabled))  # -> _on_param -> _switch
        else:
            self._evaluate()
        if enabled and self.machine.state is DetectionState.WARMING:
            self._pending.append((req, self._clock()))
            return CommandReply(MavResult.IN_PROGRESS, progress=0, follow_up=True, reason="model warming up")
        return CommandReply(MavResult.ACCEPTED)

    def _select_profile(self, req: CommandRequest) -> CommandReply:
        profiles = list(self._detector.profiles())
        if not profiles:
            return CommandReply(MavResult.UNSUPPORTED, reason="the detector has no selectable profiles")
        index = whole(req, 2, "profile index", 0, 255)
        if index >= len(profiles):
            return denied(f"profile {index}: allowed 0..{len(profiles) - 1} ({', '.join(profiles)})")
        if self.machine.state is DetectionState.WARMING:
            return CommandReply(MavResult.TEMPORARILY_REJECTED, reason="model warming up; retry later")
        self._detector.select_profile(index)
        self._outbox.post(f"Detector profile {profiles[index]}", SEVERITY_INFO)
        return CommandReply(MavResult.ACCEPTED)

    def tick(self) -> list[FinalAck]:
        """Re-evaluate the state from the detector; returns the final ACKs now due."""
        self._evaluate()
        due: list[FinalAck] = []
        now = self._clock()
        keep: list[tuple[CommandRequest, float]] = []
        for req, t0 in self._pending:
            if self.machine.running:
                due.append(FinalAck(req, MavResult.ACCEPTED))
            elif not self.machine.enabled:
                due.append(FinalAck(req, MavResult.FAILED))  # switched off before it got warm
            elif now - t0 > self._warmup_timeout_s:
                due.append(FinalAck(req, MavResult.FAILED))
                self._outbox.post("Detection warm-up timed out", SEVERITY_WARNING)
            else:
                keep.append((req, t0))
        self._pending = keep
        return due
