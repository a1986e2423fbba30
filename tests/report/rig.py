"""A report rig over real UDP: the real MavlinkLink + ReportSink sending to a GroundTool."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass

from payload_app.mavlink.dialect import load_dialect
from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings
from payload_app.report.gcs import GroundTool
from payload_app.report.settings import ReportSettings
from payload_app.report.sink import ReportSink, SentReportLog, TrackMirror
from tests.ports import free_udp_port

D = load_dialect("payload_app")


@dataclass
class ReportRig:
    link: MavlinkLink
    sink: ReportSink
    gcs: GroundTool


@asynccontextmanager
async def report_rig(settings: ReportSettings | None = None, *, store: SentReportLog | None = None,
                     mirror: TrackMirror | None = None) -> AsyncIterator[ReportRig]:
    port = free_udp_port()
    async with GroundTool(f"udpin:127.0.0.1:{port}", dialect=D) as gcs:
        link = MavlinkLink(LinkSettings(url=f"udpout:127.0.0.1:{port}", message_rates_hz={}), dialect=D)
        async with link:
            sink = ReportSink(settings or ReportSettings(), link, D, store=store, mirror=mirror,
                              fov_deg=(60.0, 47.0))
            async with sink:
                yield ReportRig(link, sink, gcs)
