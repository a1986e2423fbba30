"""Commands as control sees them: one normalized request type for COMMAND_LONG and COMMAND_INT,
a reply (the COMMAND_ACK result plus the messages that follow it) and parameter checks.

MAV_RESULT values are the MAVLink common ones (ACCEPTED 0, TEMPORARILY_REJECTED 1, DENIED 2,
UNSUPPORTED 3, FAILED 4, IN_PROGRESS 5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any


class MavResult(IntEnum):
    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class Cmd(IntEnum):
    """Command ids handled here (MAV_CMD)."""

    DO_DIGICAM_CONTROL = 203
    DO_SET_CAM_TRIGG_DIST = 206
    SET_MESSAGE_INTERVAL = 511
    REQUEST_MESSAGE = 512
    REQUEST_CAMERA_INFORMATION = 521
    REQUEST_CAMERA_SETTINGS = 522
    REQUEST_STORAGE_INFORMATION = 525
    REQUEST_CAMERA_CAPTURE_STATUS = 527
    SET_CAMERA_MODE = 530
    IMAGE_START_CAPTURE = 2000
    IMAGE_STOP_CAPTURE = 2001
    CAMERA_TRACK_POINT = 2004
    CAMERA_TRACK_RECTANGLE = 2005
    CAMERA_STOP_TRACKING = 2010
    VIDEO_START_CAPTURE = 2500
    VIDEO_STOP_CAPTURE = 2501
    USER_1 = 31010


@dataclass(frozen=True)
class CommandRequest:
    """A received command. ``params`` are param1..param7 (COMMAND_INT's x, y become floats)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int
    target_system: int
    target_component: int
    signed: bool
    confirmation: int = 0

    @classmethod
    def from_message(cls, msg: Any) -> CommandRequest:
        """From a pymavlink COMMAND_LONG or COMMAND_INT message."""
        if msg.get_type() == "COMMAND_INT":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            confirmation = 0
        else:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            confirmation = int(msg.confirmation)
        return cls(
            command=int(msg.command), params=tuple(float(p) for p in params),  # type: ignore[arg-type]
            source_system=msg.get_srcSystem(), source_component=msg.get_srcComponent(),
            target_system=int(msg.target_system), target_component=int(msg.target_component),
            signed=bool(msg.get_signed()), confirmation=confirmation,
        )

    def param(self, n: int) -> float:
        """param ``n`` (1-based)."""
        return self.params[n - 1]


@dataclass(frozen=True)
class CommandReply:
    """What to answer: the ACK result and the messages sent right after the ACK."""

    result: MavResult
    messages: tuple[Any, ...] = ()
    reason: str = ""
    progress: int = 0
    follow_up: bool = False
    """True when a final ACK will follow this IN_PROGRESS one."""
    extra: dict[str, Any] = field(default_factory=dict)


def denied(reason: str) -> CommandReply:
    return CommandReply(MavResult.DENIED, reason=reason)


class BadParam(ValueError):
    """A command parameter is missing, NaN or out of its allowed range."""


def finite(request: CommandRequest, n: int, name: str) -> float:
    value = request.param(n)
    if not math.isfinite(value):
        raise BadParam(f"command {request.command} param{n} ({name}) = {value!r}: must be a finite number")
    return value


def whole(request: CommandRequest, n: int, name: str, lo: int, hi: int) -> int:
    value = finite(request, n, name)
    if value != round(value) or not lo <= value <= hi:
        raise BadParam(f"command {request.command} param{n} ({name}) = {value!r}: must be a whole number in "
                       f"[{lo}, {hi}]")
    return int(value)


def unit(request: CommandRequest, n: int, name: str) -> float:
    """A normalized image coordinate or size: finite and within [0, 1]."""
    value = finite(request, n, name)
    if not 0.0 <= value <= 1.0:
        raise BadParam(f"command {request.command} param{n} ({name}) = {value!r}: must be within [0, 1]")
    return value
