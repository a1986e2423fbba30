"""Time stamps of a trigger: local monotonic time, autopilot boot time and UTC.

The autopilot clock comes through a :class:`ClockMapper`, implemented by
:class:`payload_app.mavlink.timesync.TimeSync`; this package depends only on the protocol.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

log = logging.getLogger(__name__)


@runtime_checkable
class ClockMapper(Protocol):
    """Maps local ``time.monotonic_ns()`` to autopilot ``time_boot_ms`` (None until synchronised)."""

    def boot_ms_from_mono_ns(self, t_mono_ns: int) -> float | None: ...


@runtime_checkable
class UtcMapper(Protocol):
    """Optional extra of a clock mapper: UTC of an autopilot instant (e.g. from SYSTEM_TIME / GPS)."""

    def unix_s_from_boot_ms(self, t_boot_ms: float) -> float | None: ...


@dataclass(frozen=True)
class Stamp:
    """One instant in the three time bases: local ns, autopilot boot ms (or None), Unix seconds."""

    t_mono_ns: int
    t_boot_ms: float | None
    t_unix_s: float


class Stamper:
    """Stamps instants and counts clock jumps.

    * boot time going backwards between stamps (autopilot reboot, time-sync reset) counts a
      ``boot_jump``; the new value is used as is (the telemetry resets its history too).
    * UTC moving more than ``unix_jump_s`` away from monotonic progress (NTP step, GPS time
      set) counts a ``unix_jump``.
    Local monotonic time never jumps; it is the time base everything is keyed by.

    UTC comes from the mapper when it is also a :class:`UtcMapper` and answers (autopilot GPS
    time: right even when the companion computer's clock is not), else from the local clock.
    """

    def __init__(
        self,
        mapper: ClockMapper | None = None,
        *,
        unix_ns: Callable[[], int] = time.time_ns,
        mono_ns: Callable[[], int] = time.monotonic_ns,
        unix_jump_s: float = 1.0,
    ) -> None:
        self.mapper = mapper
        self._unix_ns = unix_ns
        self._mono_ns = mono_ns
        self._unix_jump_ns = int(unix_jump_s * 1e9)
        self._last: Stamp | None = None
        self._unix_minus_mono_ns: int | None = None
        self.boot_jumps = 0
        self.unix_jumps = 0

    def stamp(self, t_mono_ns: int) -> Stamp:
        """Stamp the local instant ``t_mono_ns`` (recent: UTC is taken from the clock now)."""
        t_boot_ms = self.mapper.boot_ms_from_mono_ns(t_mono_ns) if self.mapper is not None else None
        offset = self._unix_ns() - self._mono_ns()
        if self._unix_minus_mono_ns is not None and abs(offset - self._unix_minus_mono_ns) > self._unix_jump_ns:
            self.unix_jumps += 1
            log.warning("UTC clock jumped by %.3f s", (offset - self._unix_minus_mono_ns) / 1e9)
        self._unix_minus_mono_ns = offset
        last = self._last
        if last is not None and last.t_boot_ms is not None and t_boot_ms is not None and t_boot_ms < last.t_boot_ms:
            self.boot_jumps += 1
            log.warning("autopilot boot time went back %.0f ms -> %.0f ms", last.t_boot_ms, t_boot_ms)
        t_unix_s = (t_mono_ns + offset) / 1e9
        if t_boot_ms is not None and isinstance(self.mapper, UtcMapper):
            t_unix_s = self.mapper.unix_s_from_boot_ms(t_boot_ms) or t_unix_s
        stamp = Stamp(t_mono_ns, t_boot_ms, t_unix_s)
        self._last = stamp
        return stamp
