"""The trigger scheduler: when to take a frame set, with one time stamp for all three sensors.

Modes (``TriggerSettings.mode``):

* ``time``: every ``1 / rate_hz``. The schedule keeps its cadence (no drift); if the loop
  stalls longer than ``stall_resync_periods`` periods, the missed triggers are counted and
  the schedule re-anchors at the present instead of firing a burst.
* ``distance``: whenever the vehicle has moved ``distance_m`` horizontally since the last
  trigger; positions come from the caller (:meth:`TriggerScheduler.update_position`).
* ``command``: nothing by itself.

:meth:`TriggerScheduler.set_distance` (MAV_CMD_DO_SET_CAM_TRIGG_DIST) switches any mode to
distance triggering at run time (and back with ``None``/0).

In every mode :meth:`~TriggerScheduler.start_capture` starts a commanded capture (``count``
frame sets, one every ``interval_s``; ``count = 0`` runs until :meth:`stop_capture`), which
replaces the mode's own schedule while it runs. Distance and command triggers never come
sooner than ``min_interval_ms`` after the previous trigger of any kind (a request inside
that gap is deferred, not lost); the time schedule keeps its own cadence.

The core (:meth:`poll`) is pure given ``now_ns``; :meth:`next` is the asyncio driver. All
methods must be called from the event loop's thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import pymap3d

from payload_app.sensors.clock import ClockMapper, Stamper
from payload_app.sensors.settings import TriggerSettings

TriggerReason = Literal["time", "distance", "command"]
_MAX_SLEEP_S = 0.25


@dataclass(frozen=True)
class Trigger:
    """One trigger instant, applied to all three sensors.

    ``t_mono_ns`` is local ``time.monotonic_ns()``; ``t_boot_ms`` the autopilot boot time
    (None until time sync converges); ``t_unix_s`` UTC seconds. ``capture`` marks frame sets
    a capture command asked for (the camera protocol reports and records those).
    """

    seq: int
    t_mono_ns: int
    reason: TriggerReason
    t_boot_ms: float | None
    t_unix_s: float
    capture: bool = False


@dataclass
class TriggerStats:
    fired: int = 0
    missed: int = 0
    by_reason: dict[str, int] = field(default_factory=lambda: {"time": 0, "distance": 0, "command": 0})


@dataclass
class _Capture:
    interval_ns: int
    remaining: int | None  # None: until stopped
    next_ns: int


class TriggerScheduler:
    """Decides trigger instants (see module doc)."""

    def __init__(
        self,
        settings: TriggerSettings,
        clock: ClockMapper | None = None,
        *,
        now_ns: Callable[[], int] = time.monotonic_ns,
        stamper: Stamper | None = None,
    ) -> None:
        self._s = settings
        self.now_ns = now_ns
        """The local clock triggers are stamped with (``time.monotonic_ns`` unless a test injects one)."""
        self.stamper = stamper or Stamper(clock)
        self.period_ns = round(1e9 / settings.rate_hz)
        self._min_gap_ns = round(settings.min_interval_ms * 1e6)
        self._next_time_ns: int | None = None
        self._capture: _Capture | None = None
        self._distance_due = False
        self._ref_position: tuple[float, float, float] | None = None
        self._last_position: tuple[float, float, float] | None = None
        self._last_fire_ns: int | None = None
        self._distance_m: float | None = settings.distance_m if settings.mode == "distance" else None
        self._seq = 0
        self.stats = TriggerStats()
        self._wake: asyncio.Event | None = None

    @property
    def mode(self) -> str:
        """The mode in force: ``distance`` while :meth:`set_distance` holds a spacing, else the configured one."""
        return "distance" if self._distance_m is not None else self._s.mode

    @property
    def distance_m(self) -> float | None:
        """Spacing of distance triggering (m) when in force, else None."""
        return self._distance_m

    def set_distance(self, distance_m: float | None, *, trigger_now: bool = False) -> None:
        """Trigger every ``distance_m`` metres of horizontal travel (None or 0: back to the configured
        mode); ``trigger_now`` also takes one frame set at once (DO_SET_CAM_TRIGG_DIST param3)."""
        if distance_m is not None and not (math.isfinite(distance_m) and distance_m >= 0):
            raise ValueError(f"trigger distance must be >= 0 m, got {distance_m}")
        configured = self._s.distance_m if self._s.mode == "distance" else None
        self._distance_m = distance_m if distance_m else configured
        self._ref_position = self._last_position
        self._distance_due = trigger_now and self._distance_m is not None
        self._next_time_ns = None
        self._notify()

    @property
    def capturing(self) -> bool:
        """True while a commanded capture is running."""
        return self._capture is not None

    # -- inputs -------------------------------------------------------------------------------
    def update_position(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> None:
        """A new vehicle position (WGS84, AMSL); in distance mode, arms a trigger after ``distance_m``."""
        if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0 and math.isfinite(alt_amsl_m)):
            raise ValueError(f"position ({lat_deg}, {lon_deg}, {alt_amsl_m}) is not a valid WGS84 lat/lon/alt")
        pos = (lat_deg, lon_deg, alt_amsl_m)
        self._last_position = pos
        if self._distance_m is None:
            return
        if self._ref_position is None:
            self._ref_position, self._distance_due = pos, True  # first position: take a frame set
        else:
            n, e, _ = pymap3d.geodetic2ned(*pos, *self._ref_position)
            if math.hypot(n, e) >= self._distance_m:
                self._distance_due = True
        self._notify()

    def start_capture(self, interval_s: float, count: int) -> None:
        """Commanded capture: ``count`` frame sets (0 = until stopped), one every ``interval_s``.

        The first is taken now. ``interval_s`` may be 0 only for ``count = 1`` (a single shot).
        """
        if count < 0:
            raise ValueError(f"capture count must be >= 0 (0 = until stopped), got {count}")
        if not math.isfinite(interval_s) or interval_s < 0:
            raise ValueError(f"capture interval must be >= 0 s, got {interval_s}")
        if interval_s == 0 and count != 1:
            raise ValueError(f"capture interval 0 s is only allowed for a single frame (count 1), got count {count}")
        interval_ns = max(round(interval_s * 1e9), self._min_gap_ns)
        self._capture = _Capture(interval_ns, count or None, self.now_ns())
        self._notify()

    def stop_capture(self) -> None:
        """End a commanded capture (harmless when none runs); the mode's schedule resumes."""
        if self._capture is not None:
            self._capture = None
            self._next_time_ns = None
        self._notify()

    # -- core ---------------------------------------------------------------------------------
    def _time_due(self, now: int) -> bool:
        if self._next_time_ns is None:
            self._next_time_ns = now
        late = now - self._next_time_ns
        if late < 0:
            return False
        if late > self._s.stall_resync_periods * self.period_ns:
            self.stats.missed += late // self.period_ns
            self._next_time_ns = now + self.period_ns
        else:
            self._next_time_ns += self.period_ns
        return True

    def _capture_due(self, now: int) -> bool:
        cap = self._capture
        assert cap is not None
        if now < cap.next_ns:
            return False
        cap.next_ns = max(cap.next_ns + cap.interval_ns, now + 1)
        if cap.remaining is not None:
            cap.remaining -= 1
            if cap.remaining <= 0:
                self._capture = None
                self._next_time_ns = None  # the mode's schedule re-anchors
        return True

    def poll(self, now_ns: int) -> Trigger | None:
        """The trigger due at ``now_ns``, or None. Advances the schedule when it fires."""
        gap_ok = self._last_fire_ns is None or now_ns - self._last_fire_ns >= self._min_gap_ns
        reason: TriggerReason | None = None
        if self._capture is not None:
            if gap_ok and self._capture_due(now_ns):
                reason = "command"
        elif self.mode == "time":
            if self._time_due(now_ns):
                reason = "time"
        elif self.mode == "distance" and self._distance_due and gap_ok:
            self._distance_due = False
            self._ref_position = self._last_position
            reason = "distance"
        if reason is None:
            return None
        self._last_fire_ns = now_ns
        stamp = self.stamper.stamp(now_ns)
        trig = Trigger(self._seq, now_ns, reason, stamp.t_boot_ms, stamp.t_unix_s, capture=reason == "command")
        self._seq += 1
        self.stats.fired += 1
        self.stats.by_reason[reason] += 1
        return trig

    def next_due_ns(self, now_ns: int) -> int | None:
        """Earliest instant a trigger may fire (None: waiting for a position or command)."""
        if self._capture is None and self.mode == "time":
            return self._next_time_ns if self._next_time_ns is not None else now_ns
        if self._capture is not None:
            due = self._capture.next_ns
        elif self._distance_due:
            due = now_ns
        else:
            return None
        if self._last_fire_ns is not None:
            due = max(due, self._last_fire_ns + self._min_gap_ns)
        return due

    # -- asyncio driver -----------------------------------------------------------------------
    def _notify(self) -> None:
        if self._wake is not None:
            self._wake.set()

    async def next(self) -> Trigger:
        """Wait for and return the next trigger."""
        if self._wake is None:
            self._wake = asyncio.Event()
        while True:
            now = self.now_ns()
            trig = self.poll(now)
            if trig is not None:
                return trig
            due = self.next_due_ns(now)
            timeout = _MAX_SLEEP_S if due is None else min(_MAX_SLEEP_S, max(0.0, (due - now) / 1e9))
            self._wake.clear()
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._wake.wait(), timeout)

    def __aiter__(self) -> TriggerScheduler:
        return self

    async def __anext__(self) -> Trigger:
        return await self.next()
