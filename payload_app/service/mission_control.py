"""Wiring of mission control and reports on one link (composition: the service builds it).

:func:`build_mission_control` builds the parameter table (persisted in the state directory), the
report sink (with the optional ADS-B mirror) and the control server, and connects them: the
parameters ``RPT_RATE_HZ``/``ADSB_MIRROR`` drive the sink, SET_MESSAGE_INTERVAL and
CAMERA_TRACK_* reach it, and CAMERA_CAPTURE_STATUS counts its captured frame sets.
:class:`MissionControl` is an async context manager that starts and stops them in order.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType, TracebackType

from payload_app.control.parameters import ParameterTable, payload_parameters
from payload_app.control.protocols import CaptureController, DetectorControl
from payload_app.control.server import ControlServer
from payload_app.control.settings import ControlSettings
from payload_app.mavlink.protocols import MessageLink
from payload_app.report.adsb_mirror import AdsbMirror
from payload_app.report.settings import ReportSettings
from payload_app.report.sink import ReportRecorder, ReportSink


@dataclass
class MissionControl:
    """The control server, the report sink and their shared parameters."""

    server: ControlServer
    sink: ReportSink
    params: ParameterTable
    mirror: AdsbMirror | None = None
    _stack: contextlib.AsyncExitStack = field(default_factory=contextlib.AsyncExitStack)

    async def __aenter__(self) -> MissionControl:
        await self._stack.enter_async_context(self.sink)
        await self._stack.enter_async_context(self.server)
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self._stack.aclose()


def build_mission_control(
    control: ControlSettings, report: ReportSettings, link: MessageLink, dialect: ModuleType, *,
    capture: CaptureController, detector: DetectorControl, state_dir: Path, autopilot_url: str,
    store: ReportRecorder | None = None, mirror_link: MessageLink | None = None, signed: bool = False,
    fov_deg: tuple[float, float] = (float("nan"), float("nan")),
) -> MissionControl:
    """Build and connect control and reports (see the module docstring).

    ``mirror_link``: a second link on ``report.adsb_mirror_url`` (GCS only); without it no mirror
    is built. ``signed``: the link signs (requires signed commands, counts signature bytes).
    Raises ``ValueError`` when the mirror endpoint is the autopilot's.
    """
    params = ParameterTable(payload_parameters(control, report), Path(state_dir) / control.parameters_file)
    mirror = None
    if mirror_link is not None:
        mirror = AdsbMirror(report, mirror_link, dialect, autopilot_url=autopilot_url, autopilot_link=link)
    sink = ReportSink(report, link, dialect, store=store, mirror=mirror, signed=signed, fov_deg=fov_deg)
    sink.bind_parameters(params)
    server = ControlServer(
        control, link, dialect, capture=capture, detector=detector, params=params, storage_dir=Path(state_dir),
        rates=sink, tracking=sink, images_captured=lambda: sink.images_captured, require_signed=signed,
    )
    return MissionControl(server, sink, params, mirror)
