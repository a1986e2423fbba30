"""Report sink: parameters and SET_MESSAGE_INTERVAL change its streams; the budget is configurable."""

from __future__ import annotations

import asyncio

import pytest

from payload_app.control.parameters import ParameterTable, payload_parameters
from payload_app.control.settings import ControlSettings
from payload_app.report.settings import ReportSettings
from tests.report.factories import make_track
from tests.report.rig import D, report_rig


def test_parameters_and_message_intervals_drive_the_streams() -> None:
    async def scenario() -> None:
        async with report_rig(ReportSettings(primary_track_rate_hz=10.0)) as rig:
            sink, gcs = rig.sink, rig.gcs
            params = ParameterTable(payload_parameters(ControlSettings(), ReportSettings()))
            sink.bind_parameters(params)
            params.set("RPT_RATE_HZ", 0.5)
            assert sink.scheduler.period_s == pytest.approx(2.0)
            assert sink.set_message_interval(D.MAVLINK_MSG_ID_PAYLOAD_TRACK_REPORT, 250_000)
            assert sink.scheduler.period_s == pytest.approx(0.25)
            assert not sink.set_message_interval(33, 100_000)  # GLOBAL_POSITION_INT is not ours
            assert sink.set_message_interval(276, -1)  # stop the primary-track stream
            for _ in range(5):
                sink.on_tracks([make_track(1)])
                await asyncio.sleep(0.1)
            assert gcs.message_counts["CAMERA_TRACKING_GEO_STATUS"] == 0
            assert gcs.message_counts["PAYLOAD_TRACK_REPORT"] >= 2
            assert sink.set_message_interval(276, 0)  # back to the default rate
            await asyncio.sleep(0.4)
            assert gcs.message_counts["CAMERA_TRACKING_GEO_STATUS"] >= 2

    asyncio.run(scenario())


def test_budget_must_leave_room_for_reports() -> None:
    async def scenario() -> None:
        with pytest.raises(ValueError, match="reserved_bytes_s 500 must be below bandwidth_bytes_s 400"):
            async with report_rig(ReportSettings(bandwidth_bytes_s=400, reserved_bytes_s=500)):
                pass

    asyncio.run(scenario())
