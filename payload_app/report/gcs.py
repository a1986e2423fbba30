"""The ground tool: receive the payload's reports, show a live vehicle table, write GeoJSON and a map.

:class:`GroundTool` listens on a MAVLink URL (``udpin:HOST:PORT`` to be sent to, ``udpout:HOST:PORT``
to join a hub or router), heartbeats as a GCS (system 255, component 190, 1 Hz) so routers learn
it, decodes every report type (:mod:`payload_app.report.received`) and keeps all of them in
arrival order. Usable in-process (``async with GroundTool(url) as gcs: ...``) and from the CLI
(``payload-app gcs``). Signed packets are accepted without verification (the tool has no key).

What comes from the air is untrusted: message ids outside the dialect are counted in one
``UNKNOWN`` bucket (a flood of made-up ids cannot grow the counters), only the latest
``STATUSTEXT_KEEP`` STATUSTEXT are kept, and their control characters (terminal escape
sequences, bells, carriage returns) are replaced by ``?`` before they are stored or printed.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys
import time
from collections import Counter, deque
from collections.abc import Callable
from pathlib import Path
from types import ModuleType, TracebackType
from typing import Any, TextIO

from payload_app.aio import cancel_and_wait
from payload_app.mavlink.dialect import load_dialect
from payload_app.mavlink.parser import PacketParser
from payload_app.mavlink.transport import make_transport
from payload_app.mavlink.urls import parse_url
from payload_app.report.received import ReceivedReport, decode_report, reports_geojson

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
DEFAULT_MAX_AGE_S = 10.0
"""Tracks unheard of for this long age out of the table (a coasting track is re-reported at
``report.report_rate_hz``, so silence means the payload stopped reporting it)."""
UNKNOWN_BUCKET = "UNKNOWN"
"""``message_counts`` key of every message whose id the dialect does not know."""
STATUSTEXT_KEEP = 100


def printable(text: str) -> str:
    """``text`` with every non-printable character (C0/C1 controls, DEL, bidi overrides) as ``?``."""
    return "".join(c if c.isprintable() else "?" for c in text)


class GroundTool:
    """Receives and decodes reports on ``listen_url`` (see the module docstring)."""

    def __init__(self, listen_url: str, *, dialect: ModuleType | None = None, heartbeat_hz: float = 1.0,
                 max_age_s: float | None = DEFAULT_MAX_AGE_S) -> None:
        if max_age_s is not None and not max_age_s > 0:
            raise ValueError(f"max_age_s {max_age_s!r}: must be > 0 seconds (or None: never age out)")
        self.max_age_s = max_age_s
        """A track without a report for this long leaves the table and the map's current tracks."""
        self.url = parse_url(listen_url)
        self._d = dialect if dialect is not None else load_dialect("payload_app")
        self._transport = make_transport(self.url)
        self._parser = PacketParser(self._d)
        self._encoder = self._d.MAVLink(None, GCS_SYSTEM_ID, GCS_COMPONENT_ID)
        self._heartbeat_s = 1.0 / heartbeat_hz
        self._task: asyncio.Task[None] | None = None
        self.reports: list[ReceivedReport] = []
        self.message_counts: Counter[str] = Counter()
        self.statustexts: deque[str] = deque(maxlen=STATUSTEXT_KEEP)
        """The latest STATUSTEXT, made printable (:func:`printable`)."""
        self._event = asyncio.Event()
        self.listeners: list[Callable[[Any], None]] = []
        """Called with every decoded message (e.g. :meth:`payload_app.missions.upload.MissionClient.on_message`)."""
        self.status_lines: list[Callable[[], str]] = []
        """Extra lines under the table (e.g. mission progress)."""

    # ---- lifecycle --------------------------------------------------------------------------
    async def __aenter__(self) -> GroundTool:
        await self.start()
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    async def start(self) -> None:
        await self._transport.open(self._on_bytes)
        self._task = asyncio.get_running_loop().create_task(self._heartbeat_loop(), name="gcs-heartbeat")

    async def close(self) -> None:
        await cancel_and_wait(self._task)
        self._task = None
        await self._transport.close()

    async def _heartbeat_loop(self) -> None:
        while True:
            self.send(self._d.MAVLink_heartbeat_message(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 4, 3))
            await asyncio.sleep(self._heartbeat_s)

    def send(self, msg: Any) -> bool:
        """Send a message as the GCS (e.g. a COMMAND_LONG to the payload)."""
        return self._transport.write(msg.pack(self._encoder))

    # ---- receive ----------------------------------------------------------------------------
    def _on_bytes(self, data: bytes, is_datagram: bool) -> None:
        now = time.time()
        for msg in self._parser.feed(data):
            kind = msg.get_type()
            self.message_counts[UNKNOWN_BUCKET if kind.startswith("UNKNOWN_") else kind] += 1
            if kind == "STATUSTEXT":
                self.statustexts.append(printable(str(msg.text)))
            for listener in self.listeners:
                listener(msg)
            report = decode_report(msg, t_rx_unix_s=now)
            if report is not None:
                self.reports.append(report)
        if is_datagram:
            self._parser.end_datagram()
        self._event.set()

    async def wait_for(self, msg_type: str, count: int = 1, timeout_s: float = 5.0) -> bool:
        """Wait until ``count`` messages of ``msg_type`` have arrived in total."""
        deadline = time.monotonic() + timeout_s
        while self.message_counts[msg_type] < count:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self._event.clear()
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._event.wait(), remaining)
        return True

    # ---- views ------------------------------------------------------------------------------
    def vehicles(self, now_unix_s: float | None = None) -> dict[int, ReceivedReport]:
        """Latest PAYLOAD_TRACK_REPORT per track id; lost tracks and tracks unheard of for more than
        ``max_age_s`` (receive time, against ``now_unix_s``, default now) removed."""
        latest: dict[int, ReceivedReport] = {}
        for r in self.reports:
            if r.msg_type == "PAYLOAD_TRACK_REPORT" and r.track_id is not None:
                if r.state == "lost":
                    latest.pop(r.track_id, None)
                else:
                    latest[r.track_id] = r
        if self.max_age_s is not None:
            now = time.time() if now_unix_s is None else now_unix_s
            latest = {tid: r for tid, r in latest.items() if now - r.t_rx_unix_s <= self.max_age_s}
        return latest

    def table(self, now_unix_s: float | None = None) -> str:
        """The live vehicle table: id, position, speed, accuracy, state, age."""
        now = time.time() if now_unix_s is None else now_unix_s
        lines = [f"{'id':>6} {'lat_deg':>11} {'lon_deg':>12} {'alt_m':>7} {'speed_m_s':>9} {'h_acc_m':>7} "
                 f"{'state':>9} {'age_s':>6}"]
        for tid, r in sorted(self.vehicles(now).items()):
            lines.append(f"{tid:>6} {r.lat_deg:>11.6f} {r.lon_deg:>12.6f} {r.alt_amsl_m:>7.1f} {r.speed_m_s:>9.1f} "
                         f"{r.h_acc_m:>7.1f} {r.state:>9} {now - r.t_rx_unix_s:>6.1f}")
        counts = ", ".join(f"{k} {v}" for k, v in sorted(self.message_counts.items()))
        lines.append(f"{len(self.reports)} reports; received: {counts or 'nothing yet'}")
        if self.statustexts:
            lines.append(f"last STATUSTEXT: {self.statustexts[-1]}")
        lines += [line() for line in self.status_lines]
        return "\n".join(lines)

    def geojson(self) -> dict[str, Any]:
        """FeatureCollection: one Point per received report (:func:`~payload_app.report.received.reports_geojson`)."""
        return reports_geojson(self.reports)

    def write_geojson(self, path: Path) -> None:
        Path(path).write_text(json.dumps(self.geojson(), indent=1) + "\n", encoding="utf-8")

    def write_map(self, path: Path, *, roads: Path | None = None, now_unix_s: float | None = None) -> None:
        """A PNG map of the track reports in metres (:mod:`payload_app.report.track_map`), over the
        roads of a GeoJSON file when given; tracks lost or aged out are drawn faded."""
        from payload_app.report.track_map import plot_tracks

        plot_tracks([r for r in self.reports if r.msg_type == "PAYLOAD_TRACK_REPORT"], Path(path),
                    current=set(self.vehicles(now_unix_s)), roads=roads)

    async def run(self, duration_s: float | None, *, refresh_s: float = 1.0, out: TextIO | None = None) -> None:
        """Receive for ``duration_s`` (None: until cancelled), redrawing the table every ``refresh_s``."""
        out = sys.stdout if out is None else out  # looked up now: sys.stdout may have been replaced
        deadline = None if duration_s is None else time.monotonic() + duration_s
        clear = "\x1b[H\x1b[2J" if out.isatty() else ""
        while deadline is None or time.monotonic() < deadline:
            wait = refresh_s if deadline is None else max(0.0, min(refresh_s, deadline - time.monotonic()))
            await asyncio.sleep(wait)
            out.write(f"{clear}{self.table()}\n")
            out.flush()
