"""Mission control wired as the pipeline does it: a GCS drives detection and rates, reports flow."""

from __future__ import annotations

import asyncio
from pathlib import Path

from payload_app.control.settings import ControlSettings
from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings
from payload_app.report.settings import ReportSettings
from payload_app.report.store import SessionStore, read_rows
from payload_app.service.mission_control import build_mission_control
from tests.control.harness import D, GcsClient, WarmingDetector
from tests.control.timed_capture import TimedCapture
from tests.ports import free_udp_port
from tests.report.factories import make_frame_set, make_track


def test_gcs_drives_detection_parameters_and_receives_reports(tmp_path: Path) -> None:
    async def scenario() -> None:
        port = free_udp_port()
        link = MavlinkLink(LinkSettings(url=f"udpin:127.0.0.1:{port}", message_rates_hz={}), dialect=D)
        store = SessionStore(ReportSettings(), tmp_path / "session").open()
        async with link:
            frames: list[int] = []
            mc = build_mission_control(
                ControlSettings(), ReportSettings(), link, D, detector=WarmingDetector(warmup_s=0.2),
                capture=TimedCapture(lambda i, t: frames.append(i)), state_dir=tmp_path,
                autopilot_url=link.settings.url, store=store,
            )
            async with mc:
                c = await GcsClient(port).start()
                ack, start = await c.command(191, 31010, 1)
                assert ack.result == 5  # IN_PROGRESS while warming
                await c.expect("COMMAND_ACK", lambda m: m.command == 31010 and m.result == 0, start=start)
                c.send(D.MAVLink_param_set_message(1, 191, b"RPT_RATE_HZ", 5.0, 9))
                await c.expect("PARAM_VALUE", lambda m: m.param_id == "RPT_RATE_HZ", start=start)
                assert abs(mc.sink.scheduler.period_s - 0.2) < 1e-9
                ack, _ = await c.command(100, 2000, 0, 0, 1)
                assert ack.result == 0 and frames == [0]
                mc.sink.on_frame_set(make_frame_set(0))
                for k in range(8):
                    mc.sink.on_tracks([make_track(11, north_m=k)])
                    await asyncio.sleep(0.1)
                reports = c.of_type("PAYLOAD_TRACK_REPORT", start)
                assert len(reports) >= 3 and reports[0].state == 0 and reports[-1].state == 1
                ack, start = await c.command(100, 527, 1)
                status = await c.expect("CAMERA_CAPTURE_STATUS", start=start)
                assert status.image_count == 1
                c.close()
        store.close()
        assert {r["msg_name"] for r in read_rows(tmp_path / "session", "reports")} >= {
            "PAYLOAD_TRACK_REPORT", "CAMERA_IMAGE_CAPTURED", "CAMERA_TRACKING_GEO_STATUS"}
        assert (tmp_path / "parameters.json").exists()

    asyncio.run(scenario())
