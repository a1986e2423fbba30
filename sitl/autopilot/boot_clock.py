"""The autopilot's boot clock (``time_boot_ms``) and its relation to the local monotonic clock.

``time_boot_ms = (t_mono_ns - epoch_mono_ns) / 1e6 + epoch_boot_ms``: it runs at the rate of
``time.monotonic_ns()`` and is offset from it by a scenario-chosen amount; a reboot starts a
new epoch (the clock jumps back to a small value). Sim time ``t_s`` counts seconds since the stub
started, across reboots.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BootEpoch:
    """From ``start_mono_ns`` on, ``time_boot_ms`` counts up from ``boot_ms_at_start``."""

    start_mono_ns: int
    boot_ms_at_start: float


class BootClock:
    """Maps ``t_mono_ns`` (local ``time.monotonic_ns()``) <-> ``t_boot_ms`` <-> sim time ``t_s``."""

    def __init__(self, sim_start_mono_ns: int, boot_ms_at_start: float) -> None:
        self.sim_start_mono_ns = sim_start_mono_ns
        self.epoch = BootEpoch(sim_start_mono_ns, boot_ms_at_start)
        self.reboots = 0

    def reboot(self, at_mono_ns: int, boot_ms: float) -> None:
        """Start a new boot epoch: at ``at_mono_ns`` the clock reads ``boot_ms``."""
        self.epoch = BootEpoch(at_mono_ns, boot_ms)
        self.reboots += 1

    def boot_ms_from_mono_ns(self, t_mono_ns: int) -> float:
        """``time_boot_ms`` (float ms) of the current epoch at local time ``t_mono_ns``."""
        return (t_mono_ns - self.epoch.start_mono_ns) / 1e6 + self.epoch.boot_ms_at_start

    def mono_ns_from_boot_ms(self, t_boot_ms: float) -> int:
        return self.epoch.start_mono_ns + round((t_boot_ms - self.epoch.boot_ms_at_start) * 1e6)

    def sim_time_from_mono_ns(self, t_mono_ns: int) -> float:
        return (t_mono_ns - self.sim_start_mono_ns) / 1e9

    def sim_time_from_boot_ms(self, t_boot_ms: float) -> float:
        """Sim time (s) of a ``time_boot_ms`` of the current epoch."""
        return self.sim_time_from_mono_ns(self.mono_ns_from_boot_ms(t_boot_ms))
