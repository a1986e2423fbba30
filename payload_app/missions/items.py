"""Mission items as values, and the MAVLink numbers of the mission protocol.

A :class:`MissionItem` is one MISSION_ITEM_INT: latitude and longitude in degE7 (``x``, ``y``),
altitude ``z`` in metres in the item's ``frame`` (relative to home for the ``*_RELATIVE_ALT``
frames). Numbers are MAVLink ``common.xml`` ones; they are spelled out here so that the plan
reader and the upload client need no dialect.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import IntEnum
from typing import Any


class MavCmd(IntEnum):
    """The MAV_CMD values a mission of ours may hold."""

    NAV_WAYPOINT = 16
    NAV_LOITER_TIME = 19
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_CHANGE_SPEED = 178
    DO_DIGICAM_CONTROL = 203
    DO_SET_CAM_TRIGG_DIST = 206
    IMAGE_START_CAPTURE = 2000
    IMAGE_STOP_CAPTURE = 2001
    VIDEO_START_CAPTURE = 2500
    VIDEO_STOP_CAPTURE = 2501
    USER_1 = 31010


NAV_COMMANDS = frozenset({MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME, MavCmd.NAV_RETURN_TO_LAUNCH,
                          MavCmd.NAV_LAND, MavCmd.NAV_TAKEOFF})
"""Commands that move the vehicle (the others run when the navigation item before them completes)."""
CAMERA_COMMANDS = frozenset({MavCmd.DO_DIGICAM_CONTROL, MavCmd.DO_SET_CAM_TRIGG_DIST, MavCmd.IMAGE_START_CAPTURE,
                             MavCmd.IMAGE_STOP_CAPTURE, MavCmd.VIDEO_START_CAPTURE, MavCmd.VIDEO_STOP_CAPTURE})
"""Commands the autopilot forwards to the MAVLink camera as a COMMAND_LONG (as ArduPilot does)."""
PAYLOAD_COMMANDS = frozenset({MavCmd.USER_1})
"""Commands the autopilot forwards to the payload's supervisor component."""
SUPPORTED_COMMANDS = frozenset(MavCmd)


class MavFrame(IntEnum):
    GLOBAL = 0
    MISSION = 2
    GLOBAL_RELATIVE_ALT = 3
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6


SUPPORTED_FRAMES = frozenset(MavFrame)
ABSOLUTE_FRAMES = frozenset({MavFrame.GLOBAL, MavFrame.GLOBAL_INT})
"""Altitude above mean sea level; the other position frames are relative to home."""


class MissionResult(IntEnum):
    """MAV_MISSION_RESULT (the ``type`` of MISSION_ACK)."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


MISSION_TYPE_MISSION = 0


@dataclass(frozen=True)
class MissionItem:
    """One mission item (MISSION_ITEM_INT fields; ``x``/``y`` latitude/longitude in degE7)."""

    seq: int
    command: int
    frame: int = MavFrame.GLOBAL_RELATIVE_ALT_INT
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    current: int = 0
    autocontinue: int = 1
    mission_type: int = MISSION_TYPE_MISSION

    @property
    def lat_deg(self) -> float:
        return self.x / 1e7

    @property
    def lon_deg(self) -> float:
        return self.y / 1e7

    @property
    def has_position(self) -> bool:
        """False for 0/0 (MAVLink's "use the current position")."""
        return self.x != 0 or self.y != 0

    @property
    def is_nav(self) -> bool:
        return self.command in NAV_COMMANDS

    def renumbered(self, seq: int) -> MissionItem:
        return replace(self, seq=seq)

    @classmethod
    def from_message(cls, msg: Any) -> MissionItem:
        """From a pymavlink MISSION_ITEM_INT or (legacy, float degrees) MISSION_ITEM."""
        if msg.get_type() == "MISSION_ITEM":
            x, y = round(msg.x * 1e7), round(msg.y * 1e7)
            frame = {MavFrame.GLOBAL: MavFrame.GLOBAL_INT,
                     MavFrame.GLOBAL_RELATIVE_ALT: MavFrame.GLOBAL_RELATIVE_ALT_INT}.get(msg.frame, msg.frame)
        else:
            x, y, frame = int(msg.x), int(msg.y), int(msg.frame)
        return cls(seq=int(msg.seq), command=int(msg.command), frame=int(frame), param1=float(msg.param1),
                   param2=float(msg.param2), param3=float(msg.param3), param4=float(msg.param4), x=x, y=y,
                   z=float(msg.z), current=int(msg.current), autocontinue=int(msg.autocontinue),
                   mission_type=int(getattr(msg, "mission_type", 0)))

    def int_fields(self) -> tuple[Any, ...]:
        """The MISSION_ITEM_INT fields after the target ids: seq, frame, command, current, ... mission_type."""
        return (self.seq, self.frame, self.command, self.current, self.autocontinue, self.param1, self.param2,
                self.param3, self.param4, self.x, self.y, self.z, self.mission_type)

    def float_fields(self) -> tuple[Any, ...]:
        """The legacy MISSION_ITEM fields (degrees as floats, non-INT frames)."""
        frame = {MavFrame.GLOBAL_INT: MavFrame.GLOBAL,
                 MavFrame.GLOBAL_RELATIVE_ALT_INT: MavFrame.GLOBAL_RELATIVE_ALT}.get(MavFrame(self.frame), self.frame) \
            if self.frame in SUPPORTED_FRAMES else self.frame
        return (self.seq, int(frame), self.command, self.current, self.autocontinue, self.param1, self.param2,
                self.param3, self.param4, self.x / 1e7, self.y / 1e7, self.z, self.mission_type)


def check_item(item: MissionItem) -> MissionResult:
    """ACCEPTED if a vehicle of ours can fly ``item``, else the MISSION_ACK error to answer."""
    if item.command not in SUPPORTED_COMMANDS:
        return MissionResult.UNSUPPORTED
    if item.frame not in SUPPORTED_FRAMES:
        return MissionResult.UNSUPPORTED_FRAME
    if item.command in NAV_COMMANDS and item.has_position and not (
            -90e7 <= item.x <= 90e7 and -180e7 <= item.y <= 180e7):
        return MissionResult.INVALID
    return MissionResult.ACCEPTED
