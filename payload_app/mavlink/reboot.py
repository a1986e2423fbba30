"""Detect autopilot reboots from its boot clock going backwards.

Each message type is tracked on its own (different types are sampled at different instants
and may arrive slightly out of order); a step back of more than ``backstep_ms`` in any one of
them means the autopilot restarted.
"""

from __future__ import annotations


class BootClockWatch:
    """Feed ``(msg_type, t_boot_ms)`` pairs; :meth:`observe` returns True on a reboot."""

    def __init__(self, backstep_ms: float = 500.0) -> None:
        if backstep_ms < 0:
            raise ValueError(f"backstep_ms must be >= 0, got {backstep_ms}")
        self.backstep_ms = backstep_ms
        self._last: dict[str, float] = {}

    def observe(self, msg_type: str, t_boot_ms: float) -> bool:
        last = self._last.get(msg_type)
        if last is not None and t_boot_ms < last - self.backstep_ms:
            self._last = {msg_type: t_boot_ms}
            return True
        if last is None or t_boot_ms > last:
            self._last[msg_type] = t_boot_ms
        return False

    def reset(self) -> None:
        self._last.clear()
