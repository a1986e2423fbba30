"""The vehicle side of missions: arming, modes, mission start, progress and payload actions.

Owns the stored mission (:class:`~sitl.autopilot.mission_protocol.MissionProtocol`) and the
true flight (:class:`~sitl.autopilot.flight_path.FlightPath`). A scenario without
``hold_until_mission`` (``sitl run`` flying the scenario's ``mission_file``) holds where it starts
(armed when airborne) until a ground station uploads and starts a mission; otherwise the scripted
``[mission]`` flies until a mission is started.

* Arming: MAV_CMD_COMPONENT_ARM_DISARM (disarm only on the ground unless forced with 21196).
* Start: MAV_CMD_MISSION_START, or the AUTO mode (MAV_CMD_DO_SET_MODE / SET_MODE, custom modes of
  the scenario's ``firmware``: ArduPilot Copter AUTO 3, Plane AUTO 10; PX4 AUTO.MISSION). The
  mission flies once armed (arming in AUTO starts it). LOITER/HOLD pauses it, RTL and LAND fly
  home or down. ArduPilot keeps home at item 0 and flies from item 1; PX4 flies from item 0.
* While it flies: MISSION_CURRENT (1 Hz and on every change), MISSION_ITEM_REACHED for each
  navigation item, and each camera or payload item becomes a COMMAND_LONG to the payload:
  camera items to the camera component (the one discovered by its MAV_TYPE_CAMERA heartbeat,
  else ``autopilot.camera_component_id``), MAV_CMD_USER_1 to ``autopilot.payload_component_id``.
  A command without COMMAND_ACK is sent again after ``COMMAND_RETRY_S`` with ``confirmation``
  counted up (at most ``COMMAND_RETRIES`` times); each first ACK's delay from the instant the
  item was reached is kept in :attr:`MissionRunner.action_acks`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from payload_app.missions.items import CAMERA_COMMANDS, MavCmd, MissionItem
from sitl.autopilot.flight_path import FlightPath, holding
from sitl.autopilot.mavlink_common import mavlink
from sitl.autopilot.mission_protocol import MissionProtocol
from sitl.autopilot.plan_flight import FlightPlan, FlightSettings, MissionEvent, compile_plan
from sitl.autopilot.trajectory import Trajectory
from sitl.scenario import Scenario

log = logging.getLogger(__name__)

COMMAND_RETRY_S = 1.0
COMMAND_RETRIES = 3
MISSION_CURRENT_PERIOD_S = 1.0
FORCE_DISARM = 21196
MAV_TYPE_CAMERA = 30
MISSION_STATE_NO_MISSION, MISSION_STATE_NOT_STARTED, MISSION_STATE_ACTIVE = 1, 2, 3
MISSION_STATE_PAUSED, MISSION_STATE_COMPLETE = 4, 5

# custom modes per firmware: mode name -> custom_mode
ARDUCOPTER_MODES = {"manual": 0, "auto": 3, "guided": 4, "hold": 5, "rtl": 6, "land": 9}
ARDUPLANE_MODES = {"manual": 0, "auto": 10, "rtl": 11, "hold": 12, "guided": 15, "land": 10}
PX4_MODES = {"manual": 1 << 16, "auto": (4 << 16) | (4 << 24), "hold": (4 << 16) | (3 << 24),
             "rtl": (4 << 16) | (5 << 24), "land": (4 << 16) | (6 << 24), "guided": (6 << 16)}


@dataclass(frozen=True)
class ActionRecord:
    """A payload command sent for mission item ``seq``; ``ack_ms`` from reaching it to the first ACK."""

    seq: int
    command: int
    component_id: int
    sent_t_s: float
    result: int | None = None
    ack_ms: float | None = None


@dataclass
class _Pending:
    record: ActionRecord
    params: tuple[float, ...]
    due_mono_ns: int
    last_sent_ns: int
    confirmation: int = 0


class MissionRunner:
    """See the module doc. ``mav`` is the stub's encoder; ``sim_time_of(mono_ns)`` its sim clock."""

    def __init__(self, scenario: Scenario, seed: int, mav: mavlink.MAVLink, *, now_mono_ns: Callable[[], int],
                 sim_time_of: Callable[[int], float], hold_until_mission: bool = False) -> None:
        self.scenario = scenario
        self._seed = seed
        self._mav = mav
        self._now = now_mono_ns
        self._sim_time_of = sim_time_of
        ap = scenario.autopilot
        self._sysid, self._compid = ap.system_id, ap.component_id
        self._modes = PX4_MODES if ap.firmware == "px4" else (
            ARDUPLANE_MODES if ap.vehicle_type == "fixed_wing" else ARDUCOPTER_MODES)
        self._first_seq = 1 if ap.firmware == "ardupilot" else 0
        self.protocol = MissionProtocol(mav, self._sysid, self._compid, now_s=lambda: self._now() / 1e9,
                                        on_changed=self._on_mission_changed, on_set_current=self._set_current,
                                        retry_s=ap.mission_retry_s, timeout_s=ap.mission_timeout_s,
                                        max_items=ap.mission_max_items)
        self.scripted = not hold_until_mission
        if self.scripted:
            self.path = FlightPath(Trajectory(scenario, seed))
        else:
            start = (0.0, 0.0, -scenario.mission.start_alt_agl_m)
            airborne = scenario.mission.start_alt_agl_m > 0
            self.path = FlightPath(holding(scenario, seed, start, armed_from_s=-math.inf if airborne else None,
                                           yaw_rad=math.radians(scenario.mission.survey.heading_deg)))
        self.mode = "auto" if self.scripted else ("hold" if scenario.mission.start_alt_agl_m > 0 else "manual")
        self.current_seq = self._first_seq
        self.mission_state = MISSION_STATE_NO_MISSION
        self._plan: FlightPlan | None = None
        self._next_event = 0
        self._next_current_ns = 0
        self.cameras: set[int] = set()
        self._pending: dict[tuple[int, int], _Pending] = {}
        self.actions: list[ActionRecord] = []
        self.reached: list[tuple[float, int]] = []
        """(sim time, seq) of every MISSION_ITEM_REACHED sent."""

    # ---- state ------------------------------------------------------------------------------
    @property
    def items(self) -> tuple[MissionItem, ...]:
        return self.protocol.items

    @property
    def flying_mission(self) -> bool:
        return self._plan is not None and self.mission_state == MISSION_STATE_ACTIVE

    def custom_mode(self, flying: bool) -> int | None:
        """The heartbeat's custom mode (None: the scripted flight's own)."""
        if self.scripted:
            return None
        return self._modes.get(self.mode, 0)

    def _t_s(self) -> float:
        return self._sim_time_of(self._now())

    def armed(self) -> bool:
        return self.path.armed_at(self._t_s())

    # ---- messages and commands ----------------------------------------------------------------
    def handle(self, msg: Any) -> bool:
        """Mission protocol, SET_MODE, heartbeats (camera discovery), ACKs of our payload commands."""
        if self.protocol.handle(msg):
            return True
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.type == MAV_TYPE_CAMERA and msg.get_srcSystem() == self._sysid:
                self.cameras.add(msg.get_srcComponent())
            return True
        if kind == "SET_MODE" and msg.target_system in (0, self._sysid):
            self._set_custom_mode(int(msg.custom_mode))
            return True
        if kind == "COMMAND_ACK" and msg.target_system == self._sysid and msg.target_component == self._compid:
            self._on_ack(msg)
            return True
        return False

    def command(self, command: int, p: tuple[float, ...]) -> int | None:
        """MAV_RESULT for the vehicle commands handled here, None for the others."""
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm(p[0] == 1, force=round(p[1]) == FORCE_DISARM)
        if command == mavlink.MAV_CMD_MISSION_START:
            if not self._flyable():
                return int(mavlink.MAV_RESULT_DENIED)
            first = int(p[0])
            if first >= self._first_seq and first < len(self.items):
                self.current_seq = first
            self.mode = "auto"
            self._start_if_ready()
            return int(mavlink.MAV_RESULT_ACCEPTED)
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return int(mavlink.MAV_RESULT_DENIED)
            custom = int(p[1])
            if self._modes is PX4_MODES:
                custom = (int(p[1]) << 16) | (int(p[2]) << 24)
            return self._set_custom_mode(custom)
        if command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            return self._set_current(int(p[0]))
        return None

    def _flyable(self) -> bool:
        return any(it.is_nav for it in self.items[self._first_seq:])

    def _set_custom_mode(self, custom: int) -> int:
        names = [name for name, value in self._modes.items() if value == custom]
        if not names:
            return int(mavlink.MAV_RESULT_DENIED)
        name = names[0]
        if name == "auto" and not self._flyable():
            return int(mavlink.MAV_RESULT_DENIED)  # as ArduPilot: no AUTO without a mission
        self.scripted = False
        self.mode = name
        t = self._t_s()
        if name == "auto":
            self._start_if_ready()
        elif name in ("hold", "guided", "manual"):
            self._hold(t)
        elif name in ("rtl", "land"):
            cmd = MavCmd.NAV_RETURN_TO_LAUNCH if name == "rtl" else MavCmd.NAV_LAND
            self._fly((MissionItem(0, cmd),), 0, t, mission=False)
        return int(mavlink.MAV_RESULT_ACCEPTED)

    def _arm(self, arm: bool, *, force: bool) -> int:
        t = self._t_s()
        state = self.path.state_at(t)
        if arm == self.path.armed_at(t):
            return int(mavlink.MAV_RESULT_ACCEPTED)
        if not arm and state.alt_rel_home_m > 0.5 and not force:
            return int(mavlink.MAV_RESULT_DENIED)  # not in the air
        self.scripted = False
        self.path.take_over(t, holding(self.scenario, self._seed, state.pos_ned_m, armed_from_s=t if arm else None,
                                       yaw_rad=float(state.roll_pitch_yaw_rad[2])))
        self._stop_mission(MISSION_STATE_PAUSED if self._plan is not None else self.mission_state)
        if arm:
            self._start_if_ready()
        return int(mavlink.MAV_RESULT_ACCEPTED)

    def _set_current(self, seq: int) -> int:
        if not self._first_seq <= seq < len(self.items):
            self._send_current()  # MAVLink: answer with the current item when the new one is invalid
            return int(mavlink.MAV_RESULT_DENIED)
        self.current_seq = seq
        if self.flying_mission:
            self._fly(self.items, seq, self._t_s(), mission=True)
        self._send_current()
        return int(mavlink.MAV_RESULT_ACCEPTED)

    def _on_mission_changed(self, items: tuple[MissionItem, ...]) -> None:
        if self.flying_mission:
            self._hold(self._t_s())  # the old mission is gone: hold where we are
        self.current_seq = self._first_seq
        self.mission_state = MISSION_STATE_NOT_STARTED if items else MISSION_STATE_NO_MISSION
        self._send_current()

    # ---- flying -----------------------------------------------------------------------------
    def _start_if_ready(self) -> None:
        if self.mode == "auto" and self._flyable() and self.armed() and not self.flying_mission:
            start = self.current_seq if self.current_seq < len(self.items) else self._first_seq
            self._fly(self.items, start, self._t_s(), mission=True)

    def _hold(self, t_s: float) -> None:
        state = self.path.state_at(t_s)
        armed_from = -math.inf if self.path.armed_at(t_s) else None
        self.path.take_over(t_s, holding(self.scenario, self._seed, state.pos_ned_m, armed_from_s=armed_from,
                                         yaw_rad=float(state.roll_pitch_yaw_rad[2])))
        self._stop_mission(MISSION_STATE_PAUSED if self._plan is not None else self.mission_state)

    def _stop_mission(self, state: int) -> None:
        self._plan = None
        self.mission_state = state
        self._send_current()

    def _fly(self, items: tuple[MissionItem, ...], start_seq: int, t_s: float, *, mission: bool) -> None:
        self.scripted = False
        state = self.path.state_at(t_s)
        plan = compile_plan(items, start_seq, self.scenario.origin, np.asarray(state.pos_ned_m), t_s,
                            FlightSettings.of(self.scenario.mission))
        armed_from = -math.inf if self.path.armed_at(t_s) else t_s
        self.path.take_over(t_s, Trajectory(self.scenario, self._seed, segments=plan.segments,
                                            armed_interval_s=(armed_from, plan.touchdown_s),
                                            initial_yaw_rad=float(state.roll_pitch_yaw_rad[2])))
        self._plan = plan if mission else None
        self._next_event = 0
        if mission:
            self.mission_state = MISSION_STATE_ACTIVE
            log.info("stub: mission started at item %d (%d items, %.0f s)", start_seq, len(items),
                     plan.segments[-1].t_start_s - t_s)

    def step(self, now_ns: int) -> int:
        """Send what is due (events, MISSION_CURRENT, retries); returns the next wake-up (mono ns)."""
        wake = [now_ns + round(MISSION_CURRENT_PERIOD_S * 1e9)]
        t_s = self._sim_time_of(now_ns)
        plan = self._plan
        if plan is not None:
            events = plan.events
            while self._next_event < len(events) and events[self._next_event].t_s <= t_s:
                self._dispatch(events[self._next_event], now_ns, t_s)
                self._next_event += 1
            if self._next_event >= len(events) and self._plan is plan:
                self.mission_state = MISSION_STATE_COMPLETE
                self._plan = None
                self.current_seq = self._first_seq
                log.info("stub: mission complete")
                self._send_current()
            elif self._next_event < len(events):
                wake.append(now_ns + round((events[self._next_event].t_s - t_s) * 1e9))
        if not self.scripted:  # a scripted flight has no mission to report
            if now_ns >= self._next_current_ns:
                self._send_current()
            wake.append(self._next_current_ns)
        for key, pending in list(self._pending.items()):
            if now_ns - pending.last_sent_ns >= COMMAND_RETRY_S * 1e9:
                if pending.confirmation >= COMMAND_RETRIES:
                    log.warning("stub: no ACK from component %d for command %d", key[0], key[1])
                    del self._pending[key]
                    continue
                pending.confirmation += 1
                self._send_command(pending, now_ns)
            wake.append(pending.last_sent_ns + round(COMMAND_RETRY_S * 1e9))
        retry = self.protocol.poll()
        if retry is not None:
            wake.append(round(retry * 1e9))
        return min(wake)

    def _dispatch(self, event: MissionEvent, now_ns: int, t_s: float) -> None:
        if event.kind == "current":
            self.current_seq = event.seq
            self._send_current()
        elif event.kind == "reached":
            self._mav.mission_item_reached_send(event.seq)
            self.reached.append((event.t_s, event.seq))
        else:
            target = self._target_component(event.item)
            if target is None:
                return
            p = event.item
            params = (p.param1, p.param2, p.param3, p.param4, float(p.x), float(p.y), p.z)
            if event.item.command == MavCmd.IMAGE_START_CAPTURE:
                params = (0.0, *params[1:])  # param1 of the item chose the camera
            record = ActionRecord(event.seq, event.item.command, target, event.t_s)
            due_ns = now_ns - round((t_s - event.t_s) * 1e9)
            pending = _Pending(record, params, due_ns, now_ns)
            self._pending[(target, event.item.command)] = pending
            self._send_command(pending, now_ns)

    def _target_component(self, item: MissionItem) -> int | None:
        ap = self.scenario.autopilot
        if item.command in CAMERA_COMMANDS:
            if item.command in (MavCmd.IMAGE_START_CAPTURE, MavCmd.IMAGE_STOP_CAPTURE) and 7 <= item.param1 <= 255:
                return int(item.param1)
            return min(self.cameras) if self.cameras else ap.camera_component_id
        if item.command == MavCmd.USER_1:
            return ap.payload_component_id
        return None  # navigation-side DO items (speed) act on the flight itself

    def _send_command(self, pending: _Pending, now_ns: int) -> None:
        pending.last_sent_ns = now_ns
        r = pending.record
        self._mav.command_long_send(self._sysid, r.component_id, r.command, pending.confirmation, *pending.params)

    def _on_ack(self, msg: Any) -> None:
        key = (msg.get_srcComponent(), int(msg.command))
        pending = self._pending.pop(key, None)
        if pending is None:
            return
        ack_ms = (self._now() - pending.due_mono_ns) / 1e6
        record = pending.record
        done = ActionRecord(record.seq, record.command, record.component_id, record.sent_t_s, int(msg.result), ack_ms)
        self.actions.append(done)
        log.info("stub: payload component %d answered command %d (item %d) with %d after %.0f ms",
                 done.component_id, done.command, done.seq, done.result, ack_ms)

    def _send_current(self) -> None:
        self._next_current_ns = self._now() + round(MISSION_CURRENT_PERIOD_S * 1e9)
        state = MISSION_STATE_NO_MISSION if not self.items else self.mission_state
        mission_mode = 1 if self.mode == "auto" else 2
        self._mav.mission_current_send(self.current_seq, len(self.items), state, mission_mode)
