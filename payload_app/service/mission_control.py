"""Wiring of mission control and reports on one link (composition: the service builds it).

:func:`build_mission_control` builds the parameter table (persisted in the state directory), the
report sink (with the optional ADS-B mirror) and the control server, and connects them: the
parameters ``RPT_RATE_HZ``/``ADSB_MIRROR`` drive the sink, SET_MESSAGE_INTERVAL and
CAMERA_TRACK_* reach it, and CAMERA_CAPTURE_STATUS counts its captured frame sets. A store that
records mission events gets every received command (with its source: a mission item or a ground
station) and every MISSION_ITEM_REACHED.
:class:`MissionControl` is an async context manager that starts and stops them in order.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType, TracebackType
from typing import Protocol, runtime_checkable

from payload_app.control.commands import CommandReply, CommandRequest
from payload_app.control.parameters import ParameterSpec, ParameterTable, payload_parameters
from payload_app.control.protocols import CaptureController, DetectionSwitchProtocol
from payload_app.control.server import CommandLog, ControlServer
from payload_app.control.settings import ControlSettings
from payload_app.mavlink.protocols import MessageLink
from payload_app.report.adsb_mirror import AdsbMirror
from payload_app.report.settings import ReportSettings
from payload_app.report.sink import ReportSink, SentReportLog


@dataclass
class MissionControl:
    """The control server, the report sink and their shared parameters."""

    server: ControlServer
    sink: ReportSink
    params: ParameterTable
    mirror: AdsbMirror | None = None
    _stack: contextlib.AsyncExitStack = field(default_factory=contextlib.AsyncExitStack)

    async def __aenter__(self) -> MissionControl:
        # Closed last: every parameter set until the server stops is written (off the loop).
        self._stack.push_async_callback(asyncio.to_thread, self.params.close)
        await self._stack.enter_async_context(self.sink)
        await self._stack.enter_async_context(self.server)
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self._stack.aclose()


@runtime_checkable
class MissionEventRecorder(Protocol):
    """Where received commands and reached mission items are recorded (the flight record)."""

    def record_item_reached(self, seq: int) -> None: ...

    def record_command(self, command: int, params: Sequence[float], source_system: int, source_component: int,
                       source: str, component: int, result: int) -> None: ...


def _command_logger(events: MissionEventRecorder) -> CommandLog:
    def log_command(req: CommandRequest, component: int, reply: CommandReply, source: str) -> None:
        events.record_command(req.command, req.params, req.source_system, req.source_component, source, component,
                              int(reply.result))

    return log_command


def build_mission_control(
    control: ControlSettings, report: ReportSettings, link: MessageLink, dialect: ModuleType, *,
    capture: CaptureController, detector: DetectionSwitchProtocol, state_dir: Path, autopilot_url: str,
    store: SentReportLog | None = None, mirror_link: MessageLink | None = None, signed: bool = False,
    fov_deg: tuple[float, float] = (float("nan"), float("nan")),
    parameters: Sequence[ParameterSpec] | None = None,
) -> MissionControl:
    """Build and connect control and reports (see the module docstring).

    ``mirror_link``: a second link on ``report.adsb_mirror_url`` (GCS only); without it no mirror
    is built. ``signed``: the link signs (requires signed commands, counts signature bytes).
    ``parameters``: the parameter set with its defaults from their owners (the service passes
    :func:`payload_parameters` of the whole profile); default: from ``control`` and ``report``
    and the model defaults of the other sections.
    Raises ``ValueError`` when the mirror endpoint is the autopilot's.
    """
    specs = parameters if parameters is not None else payload_parameters(control, report)
    params = ParameterTable(specs, Path(state_dir) / control.parameters_file)
    mirror = None
    if mirror_link is not None:
        mirror = AdsbMirror(report, mirror_link, dialect, autopilot_url=autopilot_url, autopilot_link=link)
    sink = ReportSink(report, link, dialect, store=store, mirror=mirror, signed=signed, fov_deg=fov_deg)
    sink.bind_parameters(params)
    events = store if isinstance(store, MissionEventRecorder) else None
    server = ControlServer(
        control, link, dialect, capture=capture, detector=detector, params=params, storage_dir=Path(state_dir),
        rates=sink, tracking=sink, images_captured=lambda: sink.images_captured, require_signed=signed,
        command_log=None if events is None else _command_logger(events),
    )
    if events is not None:  # mission progress as the autopilot reports it, next to the commands it caused
        link.subscribe("MISSION_ITEM_REACHED", lambda msg: events.record_item_reached(int(msg.seq)))
    return MissionControl(server, sink, params, mirror)
