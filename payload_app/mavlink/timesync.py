"""Time synchronisation with the autopilot: local ``time.monotonic_ns()`` <-> autopilot boot time.

:class:`TimeSync` sends TIMESYNC requests (``tc1 = 0``, ``ts1`` = local monotonic ns) at
``rate_hz``, matches replies on the echoed ``ts1`` and on the sender being the followed
autopilot (pymavlink's TIMESYNC has no target fields), and feeds each round trip to
:class:`~payload_app.mavlink.timesync_filter.OffsetFilter`. It answers other systems' requests
with ``tc1`` = our monotonic ns. The autopilot's TIMESYNC clock is its boot clock in ns (PX4 and
ArduPilot both), so ``offset_ns = t_mono_ns - t_boot_ns``.

The filter resets when the autopilot reboots (link REBOOTED event, or its TIMESYNC time
stepping back). SYSTEM_TIME maps boot time to UTC; without it (or without GPS time) UTC comes
from the local clock through the time sync.
"""

from __future__ import annotations

import asyncio
import logging
import statistics
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import TYPE_CHECKING, Any, Literal

from payload_app.aio import cancel_and_wait
from payload_app.mavlink.health import AutopilotEvent, AutopilotState
from payload_app.mavlink.settings import TimeSyncSettings
from payload_app.mavlink.timesync_filter import OffsetFilter, SampleOutcome

if TYPE_CHECKING:
    from payload_app.mavlink.link import MavlinkLink

_log = logging.getLogger(__name__)

UtcSource = Literal["autopilot_system_time", "local_clock"]

_MAX_OUTSTANDING = 256
_RTT_HISTORY = 50
_REMOTE_BACKSTEP_NS = 500_000_000


@dataclass(frozen=True)
class TimeSyncStatus:
    """Snapshot of the time sync. ``offset_ns`` is local monotonic minus autopilot boot time."""

    offset_ns: float | None
    skew_ns_per_sample: float
    rtt_last_ms: float | None
    rtt_median_ms: float | None
    samples: int
    converged: bool
    resets: int
    requests_sent: int
    replies_matched: int
    rejected_rtt: int
    rejected_deviation: int
    requests_answered: int
    utc_source: UtcSource | None


class TimeSync:
    """TIMESYNC client/server and clock mapping; an async context manager once attached."""

    def __init__(self, settings: TimeSyncSettings, *, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.settings = settings
        self._clock_ns = clock_ns
        self._filter = OffsetFilter(settings)
        self._outstanding: OrderedDict[int, None] = OrderedDict()
        self._rtts_ms: deque[float] = deque(maxlen=_RTT_HISTORY)
        self._last_remote_ns: int | None = None
        self._unix_at_boot_s: float | None = None
        self._link: MavlinkLink | None = None
        self._unsubscribe: list[Callable[[], None]] = []
        self._task: asyncio.Task[None] | None = None
        self._requests_sent = 0
        self._replies_matched = 0
        self._requests_answered = 0

    # ----------------------------------------------------------------- wiring
    def attach(self, link: MavlinkLink) -> TimeSync:
        """Subscribe to TIMESYNC, SYSTEM_TIME and the link's autopilot events; returns self."""
        if self._link is not None:
            raise RuntimeError("TimeSync is already attached to a link")
        self._link = link
        self._unsubscribe = [
            link.subscribe("TIMESYNC", self.handle_timesync),
            link.subscribe("SYSTEM_TIME", self.handle_system_time, from_autopilot=True),
            link.on_autopilot_state(self._on_autopilot_state),
        ]
        return self

    async def __aenter__(self) -> TimeSync:
        if self._link is None:
            raise RuntimeError("attach(link) before entering TimeSync")
        self._task = asyncio.create_task(self._request_loop(), name="mavlink-timesync")
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await cancel_and_wait(self._task)
        self._task = None
        for unsubscribe in self._unsubscribe:
            unsubscribe()
        self._unsubscribe = []
        self._link = None

    async def _request_loop(self) -> None:
        period = 1.0 / self.settings.rate_hz
        while True:
            self.send_request()
            await asyncio.sleep(period)

    # ----------------------------------------------------------------- protocol
    def send_request(self) -> None:
        """Send one TIMESYNC request (only once the autopilot is known)."""
        link = self._link
        if link is None or link.autopilot_sysid is None:
            return
        ts1 = self._clock_ns()
        self._outstanding[ts1] = None
        while len(self._outstanding) > _MAX_OUTSTANDING:
            self._outstanding.popitem(last=False)
        if link.send(link.dialect.MAVLink_timesync_message(0, ts1)):
            self._requests_sent += 1

    def handle_timesync(self, msg: Any) -> None:
        """Handle a received TIMESYNC (request from anyone, or a reply to one of ours)."""
        now_ns = self._clock_ns()
        link = self._link
        if msg.tc1 == 0:
            if link is not None:
                link.send(link.dialect.MAVLink_timesync_message(now_ns, msg.ts1))
                self._requests_answered += 1
            return
        if link is None or not link.is_from_autopilot(msg) or msg.ts1 not in self._outstanding:
            return
        del self._outstanding[msg.ts1]
        self._forget_old(now_ns)
        self._replies_matched += 1
        remote_ns = int(msg.tc1)
        if self._last_remote_ns is not None and remote_ns < self._last_remote_ns - _REMOTE_BACKSTEP_NS:
            _log.warning("autopilot TIMESYNC clock went back %.1f s: resetting time sync",
                         (self._last_remote_ns - remote_ns) / 1e9)
            self.reset()
        self._last_remote_ns = remote_ns
        self.add_round_trip(int(msg.ts1), remote_ns, now_ns)

    def add_round_trip(self, t_send_ns: int, t_remote_ns: int, t_recv_ns: int) -> SampleOutcome:
        """Feed one matched round trip (local send, remote stamp, local receive) to the filter."""
        rtt_ns = t_recv_ns - t_send_ns
        self._rtts_ms.append(rtt_ns / 1e6)
        offset_ns = (t_send_ns + t_recv_ns) / 2.0 - t_remote_ns
        outcome = self._filter.add(offset_ns, rtt_ns)
        if outcome is SampleOutcome.RESET:
            _log.warning("time sync: %d consecutive samples deviate > %.0f ms; filter reset",
                         self.settings.max_consecutive_high_deviation, self.settings.max_deviation_ms)
        return outcome

    def _forget_old(self, now_ns: int) -> None:
        horizon = now_ns - int(self.settings.request_timeout_s * 1e9)
        while self._outstanding:
            oldest = next(iter(self._outstanding))
            if oldest >= horizon:
                break
            self._outstanding.popitem(last=False)

    def handle_system_time(self, msg: Any) -> None:
        """SYSTEM_TIME from the autopilot: remember UTC at its boot (if it has UTC at all)."""
        if msg.time_unix_usec > 0:
            self._unix_at_boot_s = msg.time_unix_usec / 1e6 - msg.time_boot_ms / 1e3

    def _on_autopilot_state(self, event: AutopilotEvent) -> None:
        if event.state is AutopilotState.REBOOTED:
            _log.warning("autopilot rebooted: resetting time sync")
            self.reset()

    def reset(self) -> None:
        """Forget the offset, outstanding requests and UTC mapping (autopilot rebooted)."""
        self._filter.reset()
        self._outstanding.clear()
        self._last_remote_ns = None
        self._unix_at_boot_s = None

    # ----------------------------------------------------------------- mapping
    @property
    def converged(self) -> bool:
        return self._filter.converged

    def boot_ms_from_mono_ns(self, t_mono_ns: int) -> float | None:
        """Autopilot boot time (ms) of a local monotonic instant; None until converged."""
        if not self._filter.converged:
            return None
        return (t_mono_ns - self._filter.offset_ns) / 1e6

    def mono_ns_from_boot_ms(self, t_boot_ms: float) -> int | None:
        """Local monotonic time (ns) of an autopilot boot instant; None until converged."""
        if not self._filter.converged:
            return None
        return round(t_boot_ms * 1e6 + self._filter.offset_ns)

    @property
    def utc_source(self) -> UtcSource | None:
        if self._unix_at_boot_s is not None:
            return "autopilot_system_time"
        return "local_clock" if self._filter.converged else None

    def unix_s_from_boot_ms(self, t_boot_ms: float) -> float | None:
        """UTC (Unix seconds) of an autopilot boot instant: from SYSTEM_TIME when the autopilot has
        UTC, else from the local clock through the time sync; None when neither is available."""
        if self._unix_at_boot_s is not None:
            return self._unix_at_boot_s + t_boot_ms / 1e3
        t_mono_ns = self.mono_ns_from_boot_ms(t_boot_ms)
        if t_mono_ns is None:
            return None
        return t_mono_ns / 1e9 + (time.time() - time.monotonic())

    def status(self) -> TimeSyncStatus:
        f = self._filter
        rtts = list(self._rtts_ms)
        return TimeSyncStatus(
            offset_ns=f.offset_ns if f.samples else None,
            skew_ns_per_sample=f.skew_ns,
            rtt_last_ms=rtts[-1] if rtts else None,
            rtt_median_ms=statistics.median(rtts) if rtts else None,
            samples=f.samples,
            converged=f.converged,
            resets=f.resets,
            requests_sent=self._requests_sent,
            replies_matched=self._replies_matched,
            rejected_rtt=f.rejected_rtt,
            rejected_deviation=f.rejected_deviation,
            requests_answered=self._requests_answered,
            utc_source=self.utc_source,
        )
