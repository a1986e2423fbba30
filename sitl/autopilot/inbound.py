"""What the stub answers: TIMESYNC, COMMAND_LONG/COMMAND_INT and the parameter protocol.

Replies go through the same encoder (and so the same latency, jitter and loss) as telemetry.
Commands for another system or component are ignored; every command for this one gets a
COMMAND_ACK (unknown ones MAV_RESULT_UNSUPPORTED).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from sitl.autopilot.mavlink_common import mavlink
from sitl.autopilot.params import ParamTable, ParamValue
from sitl.autopilot.streams import StreamScheduler

log = logging.getLogger(__name__)

REQUESTABLE_IDS = (mavlink.MAVLINK_MSG_ID_HOME_POSITION, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
"""Messages sent on request only (the streamed ones can be requested too)."""


class InboundHandler:
    """Dispatches received messages.

    ``send_message(msg_id)`` sends one message of that id now (False if it cannot);
    ``boot_ns_now()`` is the autopilot clock in ns for TIMESYNC ``tc1``; ``now_mono_ns()`` the
    local clock used for stream scheduling.
    """

    def __init__(
        self,
        mav: mavlink.MAVLink,
        system_id: int,
        component_id: int,
        scheduler: StreamScheduler,
        params: ParamTable,
        send_message: Callable[[int], bool],
        boot_ns_now: Callable[[], int],
        now_mono_ns: Callable[[], int],
        *,
        vehicle_commands: Callable[[int, tuple[float, ...]], int | None] | None = None,
    ) -> None:
        self._mav = mav
        self._sysid, self._compid = system_id, component_id
        self._scheduler = scheduler
        self._params = params
        self._send_message = send_message
        self._boot_ns_now = boot_ns_now
        self._now = now_mono_ns
        self._vehicle_commands = vehicle_commands
        """Arming, modes, mission start (:class:`~sitl.autopilot.mission_runner.MissionRunner`)."""
        self.commands_handled = 0

    def handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "TIMESYNC":
            self._timesync(msg)
        elif kind in ("COMMAND_LONG", "COMMAND_INT") and self._for_me(msg):
            self._command(msg)
        elif kind == "PARAM_REQUEST_LIST" and self._for_me(msg):
            for value in self._params.all():
                self._param_value(value)
        elif kind == "PARAM_REQUEST_READ" and self._for_me(msg):
            found = self._params.read(msg.param_id, msg.param_index)
            if found is None:
                log.debug("stub: PARAM_REQUEST_READ for unknown %r/%d", msg.param_id, msg.param_index)
            else:
                self._param_value(found)
        elif kind == "PARAM_SET" and self._for_me(msg):
            updated = self._params.set(msg.param_id, msg.param_value)
            if updated is None:
                log.info("stub: PARAM_SET of unknown parameter %r ignored", msg.param_id)
            else:
                self._param_value(updated)

    def _for_me(self, msg: Any) -> bool:
        return msg.target_system in (0, self._sysid) and msg.target_component in (0, self._compid)

    def _timesync(self, msg: Any) -> None:
        if msg.tc1 == 0:  # a request: answer with our clock, echo theirs (PX4/ArduPilot)
            self._mav.timesync_send(self._boot_ns_now(), msg.ts1)

    def _param_value(self, p: ParamValue) -> None:
        self._mav.param_value_send(p.name.encode("ascii"), p.value, mavlink.MAV_PARAM_TYPE_REAL32, p.count, p.index)

    def _command(self, msg: Any) -> None:
        self.commands_handled += 1
        command = msg.command
        if msg.get_type() == "COMMAND_INT":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        follow_up: int | None = None
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(int(p[0]), p[1])
        elif command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            result = mavlink.MAV_RESULT_ACCEPTED
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            wanted = int(p[0])
            ok = wanted in REQUESTABLE_IDS or self._scheduler.handles(wanted)
            result = mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED
            follow_up = wanted if ok else None
        elif command == mavlink.MAV_CMD_GET_HOME_POSITION:
            result, follow_up = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAVLINK_MSG_ID_HOME_POSITION
        elif command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, follow_up = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        else:
            vehicle = self._vehicle_commands(command, p) if self._vehicle_commands is not None else None
            result = mavlink.MAV_RESULT_UNSUPPORTED if vehicle is None else vehicle
        self._mav.command_ack_send(
            command, result, target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent()
        )
        if command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            self._mav.message_interval_send(int(p[0]), self._scheduler.interval_us(int(p[0])))
        if follow_up is not None:
            self._send_message(follow_up)

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        if not self._scheduler.handles(msg_id):
            return int(mavlink.MAV_RESULT_DENIED)
        try:
            self._scheduler.set_interval(msg_id, interval_us, self._now())
        except ValueError as exc:
            log.info("stub: SET_MESSAGE_INTERVAL denied: %s", exc)
            return int(mavlink.MAV_RESULT_DENIED)
        return int(mavlink.MAV_RESULT_ACCEPTED)
