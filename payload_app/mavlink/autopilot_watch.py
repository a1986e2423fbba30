"""Which autopilot the link follows, and whether it is alive (no I/O: the link feeds it).

The autopilot is the first HEARTBEAT with ``autopilot != MAV_AUTOPILOT_INVALID`` from
``component_id`` (and from ``system_id`` when that is set, 0 = any). After that only its
heartbeats count: it is LOST after ``timeout_s`` without one (up to twice that while received
datagrams still wait unread: the heartbeat may be behind them) and RECOVERED at the next one.
Its messages carrying ``time_boot_ms`` are checked for a step back (REBOOTED).
Times are local ``time.monotonic_ns()``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from payload_app.mavlink.health import AutopilotState
from payload_app.mavlink.reboot import BootClockWatch

_log = logging.getLogger(__name__)

MAV_AUTOPILOT_INVALID = 8


class AutopilotWatch:
    """State machine of the followed autopilot; each method returns the transition it caused."""

    def __init__(self, *, component_id: int, system_id: int = 0, timeout_s: float, backstep_ms: float) -> None:
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        self.component_id = component_id
        self.wanted_system_id = system_id
        self.timeout_ns = int(timeout_s * 1e9)
        self.sysid: int | None = None
        self.connected = False
        self.last_heartbeat_ns: int | None = None
        self.losses = 0
        self.reboots = 0
        self._boot_clock = BootClockWatch(backstep_ms)

    def is_from_autopilot(self, msg: Any) -> bool:
        if self.sysid is None:
            return False
        return bool(msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.component_id)

    def on_heartbeat(self, msg: Any, now_ns: int) -> AutopilotState | None:
        """FOUND on the first autopilot heartbeat, RECOVERED on the first after a loss."""
        if msg.autopilot == MAV_AUTOPILOT_INVALID or msg.get_srcComponent() != self.component_id:
            return None
        src = msg.get_srcSystem()
        if (self.wanted_system_id and src != self.wanted_system_id) or (self.sysid is not None and src != self.sysid):
            return None
        self.last_heartbeat_ns = now_ns
        if self.sysid is None:
            self.sysid = src
            self.connected = True
            _log.info("autopilot found: system %d (type %d, autopilot %d)", src, msg.type, msg.autopilot)
            return AutopilotState.FOUND
        if not self.connected:
            self.connected = True
            _log.warning("autopilot %d recovered", src)
            return AutopilotState.RECOVERED
        return None

    def on_message(self, msg: Any) -> AutopilotState | None:
        """REBOOTED when a message of the autopilot shows its boot clock stepping back."""
        t_boot_ms = getattr(msg, "time_boot_ms", None)
        if t_boot_ms is None or not self.is_from_autopilot(msg):
            return None
        if not self._boot_clock.observe(msg.get_type(), float(t_boot_ms)):
            return None
        self.reboots += 1
        _log.warning("autopilot %d rebooted (%s time_boot_ms went back to %s)", self.sysid, msg.get_type(), t_boot_ms)
        return AutopilotState.REBOOTED

    def check(self, now_ns: int, *, rx_backlog: Callable[[], bool] = lambda: False) -> AutopilotState | None:
        """LOST when connected and the last heartbeat is older than the timeout. While received
        datagrams wait unread (``rx_backlog()``, asked only once the heartbeat is overdue: a flood
        the loop is still working through, one a turn) a heartbeat may be among them, so the loss
        waits up to a second timeout."""
        last = self.last_heartbeat_ns
        if not self.connected or last is None:
            return None
        silent_ns = now_ns - last
        if silent_ns <= self.timeout_ns or (silent_ns <= 2 * self.timeout_ns and rx_backlog()):
            return None
        self.connected = False
        self.losses += 1
        _log.warning("autopilot %s lost: no heartbeat for %.1f s", self.sysid, self.timeout_ns / 1e9)
        return AutopilotState.LOST

    def since_heartbeat_s(self, now_ns: int) -> float | None:
        return None if self.last_heartbeat_ns is None else (now_ns - self.last_heartbeat_ns) / 1e9
