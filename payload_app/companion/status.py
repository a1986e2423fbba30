"""ONBOARD_COMPUTER_STATUS (390) at ``rate_hz`` from the supervisor component, and warnings.

:func:`encode_status` turns a :class:`~payload_app.companion.probe.CompanionSnapshot` into the
message, with the spec's "unknown" values (UINT8_MAX, INT8_MAX, INT16_MAX, UINT32_MAX) for every
slot without a sensor. :class:`HealthWarnings` decides which STATUSTEXT warnings are due (low
storage, a zone approaching throttling), each repeated at most every ``warn_repeat_s`` while it
lasts. :class:`CompanionReporter` runs both on the link (async context manager).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType, TracebackType
from typing import Any

from payload_app.companion.probe import CompanionProbe, CompanionSnapshot
from payload_app.companion.settings import CompanionSettings
from payload_app.mavlink.protocols import MessageLink

log = logging.getLogger(__name__)

UINT8_UNKNOWN = 255
INT8_UNKNOWN = 127
INT16_UNKNOWN = 32767
UINT32_UNKNOWN = 2**32 - 1
LINK_TYPE_UART = 0
LINK_TYPE_WIRED = 10

LinkBytes = Callable[[], tuple[int, int]]
"""``() -> (tx_bytes, rx_bytes)``: the MAVLink link's byte counters since it opened."""


def _u8_pct(values: tuple[float, ...], n: int) -> list[int]:
    out = [min(100, max(0, round(v))) for v in values[:n]]
    return out + [UINT8_UNKNOWN] * (n - len(out))


def _i8_c(value: float | None) -> int:
    if value is None or not math.isfinite(value):
        return INT8_UNKNOWN
    return int(min(126, max(-128, round(value))))


def _u32(value: float | None) -> int:
    if value is None or not math.isfinite(value):
        return UINT32_UNKNOWN
    return int(min(UINT32_UNKNOWN - 1, max(0, round(value))))


def encode_status(dialect: ModuleType, snap: CompanionSnapshot, *, computer_type: int, time_usec: int,
                  link_type: int, link_tx_kib_s: float | None, link_rx_kib_s: float | None) -> Any:
    """The ONBOARD_COMPUTER_STATUS message of ``snap`` (see the module doc for unknown values)."""
    cores = [_i8_c(t) for t in snap.core_temps_c[:8]]
    cores += [INT8_UNKNOWN] * (8 - len(cores))
    gpu = () if snap.gpu_pct is None else (snap.gpu_pct,)
    storage = snap.storage
    unknown4 = [UINT32_UNKNOWN] * 4
    unknown6 = [UINT32_UNKNOWN] * 6
    return dialect.MAVLink_onboard_computer_status_message(
        time_usec=time_usec,
        uptime=min(UINT32_UNKNOWN, snap.uptime_ms),
        type=computer_type,
        cpu_cores=_u8_pct(snap.cpu_cores_pct, 8),
        cpu_combined=_u8_pct(snap.cpu_combined_pct, 10),
        gpu_cores=_u8_pct(gpu, 4),
        gpu_combined=_u8_pct(gpu, 10),
        temperature_board=_i8_c(snap.board_temp_c),
        temperature_core=cores,
        fan_speed=[INT16_UNKNOWN] * 4,
        ram_usage=_u32(snap.ram_used_mib),
        ram_total=_u32(snap.ram_total_mib),
        storage_type=unknown4,
        storage_usage=[_u32(storage.used_mib), *unknown4[1:]] if storage else unknown4,
        storage_total=[_u32(storage.total_mib), *unknown4[1:]] if storage else unknown4,
        link_type=[link_type, 0, 0, 0, 0, 0],
        link_tx_rate=[_u32(link_tx_kib_s), *unknown6[1:]],
        link_rx_rate=[_u32(link_rx_kib_s), *unknown6[1:]],
        link_tx_max=unknown6,
        link_rx_max=unknown6,
        status_flags=0,
    )


class HealthWarnings:
    """Which warnings a snapshot calls for, rate-limited per kind (see the module doc)."""

    def __init__(self, settings: CompanionSettings, clock: Callable[[], float] = time.monotonic) -> None:
        self.settings = settings
        self._clock = clock
        self._last_s: dict[str, float] = {}
        self.raised = 0

    def _due(self, kind: str) -> bool:
        now = self._clock()
        last = self._last_s.get(kind)
        if last is not None and now - last < self.settings.warn_repeat_s:
            return False
        self._last_s[kind] = now
        return True

    def check(self, snap: CompanionSnapshot) -> list[str]:
        s = self.settings
        texts: list[str] = []
        st = snap.storage
        if st is not None and st.total_mib > 0:
            low = st.free_mib < s.storage_warn_free_mib or st.free_mib / st.total_mib < s.storage_warn_free_fraction
            if low and self._due("storage"):
                texts.append(f"storage low: {st.free_mib:.0f} MiB free of {st.total_mib:.0f} MiB")
            elif not low:
                self._last_s.pop("storage", None)
        hot = []
        for z in snap.zones:
            limit = s.temperature_warn_c
            if z.passive_trip_c is not None:
                limit = min(limit, z.passive_trip_c - s.trip_margin_c)
            if z.temp_c >= limit:
                hot.append(f"{z.name} {z.temp_c:.0f}C")
        if hot and self._due("temperature"):
            texts.append("near throttling: " + ", ".join(hot))
        elif not hot:
            self._last_s.pop("temperature", None)
        self.raised += len(texts)
        return texts


class CompanionReporter:
    """Sends ONBOARD_COMPUTER_STATUS and posts health warnings while entered.

    ``post_warning(text)`` queues a STATUSTEXT (the control server's rate-limited outbox);
    ``link_bytes`` gives the link's byte counters for the link rates; ``link_type`` per the
    message (0 UART, 10 wired network).
    """

    def __init__(self, settings: CompanionSettings, link: MessageLink, dialect: ModuleType, *, component_id: int,
                 storage_dir: str | Path, post_warning: Callable[[str], None], link_bytes: LinkBytes,
                 link_type: int = LINK_TYPE_WIRED) -> None:
        self.settings = settings
        self._link = link
        self._dialect = dialect
        self._component_id = component_id
        self._post_warning = post_warning
        self._link_bytes = link_bytes
        self._link_type = link_type
        self.probe = CompanionProbe(thermal_root=settings.thermal_root, gpu_load_files=settings.gpu_load_files,
                                    storage_dir=storage_dir)
        self.warnings = HealthWarnings(settings)
        self._task: asyncio.Task[None] | None = None
        self._last_bytes: tuple[float, int, int] | None = None
        self.sent = 0
        self.last: CompanionSnapshot | None = None

    async def __aenter__(self) -> CompanionReporter:
        if self.settings.enabled:
            self._task = asyncio.get_running_loop().create_task(self._loop(), name="companion-status")
        return self

    async def __aexit__(self, et: type[BaseException] | None, e: BaseException | None,
                        tb: TracebackType | None) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    def _rates_kib_s(self) -> tuple[float | None, float | None]:
        now = time.monotonic()
        tx, rx = self._link_bytes()
        last, self._last_bytes = self._last_bytes, (now, tx, rx)
        if last is None or now <= last[0]:
            return None, None
        dt = now - last[0]
        return (tx - last[1]) / 1024.0 / dt, (rx - last[2]) / 1024.0 / dt

    def send_once(self) -> CompanionSnapshot:
        """Read, send one ONBOARD_COMPUTER_STATUS and post the warnings that are due."""
        snap = self.probe.snapshot()
        tx_rate, rx_rate = self._rates_kib_s()
        msg = encode_status(self._dialect, snap, computer_type=self.settings.computer_type,
                            time_usec=time.time_ns() // 1000, link_type=self._link_type,
                            link_tx_kib_s=tx_rate, link_rx_kib_s=rx_rate)
        if self._link.send(msg, component_id=self._component_id):
            self.sent += 1
        for text in self.warnings.check(snap):
            log.warning("companion health: %s", text)
            self._post_warning(text)
        self.last = snap
        return snap

    async def _loop(self) -> None:
        period_s = 1.0 / self.settings.rate_hz
        next_s = time.monotonic()
        while True:
            try:
                if time.monotonic() >= next_s:
                    await asyncio.to_thread(self.send_once)  # sysfs reads can block briefly
                    next_s += period_s
                    if next_s < time.monotonic():
                        next_s = time.monotonic() + period_s
                self.probe.tick()
            except Exception:  # a broken sensor must never stop the service
                log.exception("companion status failed")
            await asyncio.sleep(0.1)
