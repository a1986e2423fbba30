"""CAMERA_TRACK_POINT / _RECTANGLE / STOP_TRACKING pick the primary track reported in 275/276."""

from __future__ import annotations

import asyncio
from pathlib import Path

from tests.control.harness import D, control_rig
from tests.report.factories import make_track

ACCEPTED, DENIED, UNSUPPORTED, FAILED = 0, 2, 3, 4


def test_operator_picks_the_primary_track_on_video(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with control_rig(tmp_path, with_sink=True) as rig:
            c, sink = rig.client, rig.sink
            assert sink is not None
            ack, start = await c.command(100, 512, 259)
            info = await c.expect("CAMERA_INFORMATION", start=start)
            assert info.flags & D.CAMERA_CAP_FLAGS_HAS_TRACKING_POINT
            strong = make_track(1, score=0.9)  # box (100, 120)-(140, 150) px
            weak = make_track(2, score=0.6)
            weak = type(weak)(**{**weak.__dict__, "last_box_xyxy_px": (300.0, 200.0, 340.0, 240.0)})
            sink.on_tracks([strong, weak])
            geo = await c.expect("CAMERA_TRACKING_IMAGE_STATUS", lambda m: m.tracking_status & 1, start=start)
            assert geo.rec_top_x < 0.5  # the best-scored track is primary by default
            ack, start = await c.command(100, 2004, 320 / 391, 220 / 301, 0.01)  # point at track 2
            assert ack.result == ACCEPTED
            image = await c.expect("CAMERA_TRACKING_IMAGE_STATUS", lambda m: m.tracking_status & 1, start=start)
            assert image.rec_top_x > 0.7
            ack, _ = await c.command(100, 2004, 0.99, 0.01, 0.0)  # nothing there
            assert ack.result == FAILED
            ack, _ = await c.command(100, 2005, 0.9, 0.9, 0.1, 0.1)  # corners swapped
            assert ack.result == DENIED
            ack, _ = await c.command(100, 2004, 1.5, 0.5, 0.1)  # outside the image
            assert ack.result == DENIED
            ack, _ = await c.command(100, 2005, 0.2, 0.3, 0.4, 0.6)  # rectangle around track 1
            assert ack.result == ACCEPTED
            ack, _ = await c.command(100, 2010)
            assert ack.result == ACCEPTED
            ack, _ = await c.command(100, 511, 276, 500_000)  # 2 Hz primary-track status, asked of the camera
            assert ack.result == ACCEPTED
            ack, _ = await c.command(191, 511, D.MAVLINK_MSG_ID_PAYLOAD_TRACK_REPORT, 1_000_000)
            assert ack.result == ACCEPTED and abs(sink.scheduler.period_s - 1.0) < 1e-9
            ack, _ = await c.command(191, 511, 30, 100_000)  # ATTITUDE is the autopilot's
            assert ack.result == UNSUPPORTED

    asyncio.run(scenario())


def test_tracking_commands_unsupported_without_a_track_selection(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with control_rig(tmp_path) as rig:
            ack, _ = await rig.client.command(100, 2004, 0.5, 0.5, 0.1)
            assert ack.result == UNSUPPORTED

    asyncio.run(scenario())
