"""Camera protocol on components 100-102 over real UDP: requests, capture, malformed commands."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest

from payload_app.control.parameters import ParameterTable, payload_parameters
from payload_app.control.server import ControlServer
from payload_app.control.settings import ControlSettings
from payload_app.detect.settings import DetectorSettings
from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings
from payload_app.report.settings import ReportSettings
from tests.control.harness import D, WarmingDetector, control_rig
from tests.control.timed_capture import TimedCapture

DEFAULT_FLOOR = DetectorSettings().score_threshold  # DET_MIN_CONF's default comes from its owner

ACCEPTED, DENIED, UNSUPPORTED = 0, 2, 3


def run(coro: object) -> None:
    asyncio.run(coro)  # type: ignore[arg-type]


def test_request_message_and_legacy_requests_ack_then_message(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with control_rig(tmp_path) as rig:
            c = rig.client
            for comp, model in ((100, "RGB"), (101, "Thermal LWIR"), (102, "Event")):
                ack, start = await c.command(comp, 512, 259)
                assert ack.result == ACCEPTED and ack.get_srcComponent() == comp
                info = await c.expect("CAMERA_INFORMATION", start=start)
                assert info.get_srcComponent() == comp
                assert bytes(info.model_name).rstrip(b"\0").decode() == model
                assert info.flags & D.CAMERA_CAP_FLAGS_CAPTURE_IMAGE
                kinds = [m.get_type() for m in c.received[start:] if m.get_type() in ("COMMAND_ACK",
                                                                                      "CAMERA_INFORMATION")]
                assert kinds[:2] == ["COMMAND_ACK", "CAMERA_INFORMATION"]  # ACK always first
            for cmd, msg_type in ((521, "CAMERA_INFORMATION"), (522, "CAMERA_SETTINGS"),
                                  (525, "STORAGE_INFORMATION"), (527, "CAMERA_CAPTURE_STATUS")):
                ack, start = await c.command(100, cmd, 1)
                assert ack.result == ACCEPTED, cmd
                await c.expect(msg_type, start=start)
            storage = c.of_type("STORAGE_INFORMATION")[-1]
            assert storage.total_capacity > 0 and storage.status == D.STORAGE_STATUS_READY
            ack, _ = await c.command(100, 512, 269)  # VIDEO_STREAM_INFORMATION: we have no stream
            assert ack.result == UNSUPPORTED

    run(scenario())


def test_capture_single_interval_count_digicam_and_stop(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with control_rig(tmp_path) as rig:
            c = rig.client
            ack, _ = await c.command(100, 2000, 0, 0, 1)  # single image
            assert ack.result == ACCEPTED
            await asyncio.sleep(0.05)
            assert rig.shots == [0]
            ack, _ = await c.command(100, 203, 0, 0, 0, 0, 1)  # DO_DIGICAM_CONTROL shot (ArduPilot mission)
            assert ack.result == ACCEPTED
            ack, _ = await c.command(100, 203, 0, 0, 0, 0, 0)  # p5 = 0: nothing to do, still an ACK
            assert ack.result == ACCEPTED
            await asyncio.sleep(0.05)
            assert rig.shots == [0, 1]
            ack, start = await c.command(101, 2000, 0, 0.1, 3)  # three images at 10 Hz, via another camera
            assert ack.result == ACCEPTED
            status = await c.expect("CAMERA_CAPTURE_STATUS", start=start)
            assert status.image_status == 3 and math.isclose(status.image_interval, 0.1, rel_tol=1e-6)
            await asyncio.sleep(0.5)
            assert len(rig.shots) == 5
            ack, _ = await c.command(100, 2000, 0, 0.2, 0)  # until stopped
            assert ack.result == ACCEPTED
            ack2, _ = await c.command(100, 2000, 0, 0.2, 0)  # repeat: harmless
            assert ack2.result == ACCEPTED
            await asyncio.sleep(0.5)
            ack, _ = await c.command(100, 2001)
            assert ack.result == ACCEPTED and not rig.capture.capturing
            n = len(rig.shots)
            await asyncio.sleep(0.3)
            assert len(rig.shots) == n >= 7
            ack, _ = await c.command(100, 2001)  # stop again: harmless
            assert ack.result == ACCEPTED

    run(scenario())


def test_video_capture_switches_continuous_detection(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with control_rig(tmp_path) as rig:
            c = rig.client
            ack, _ = await c.command(100, 2500)
            assert ack.result == ACCEPTED and rig.capture.capturing and rig.detector.enabled
            ack, start = await c.command(100, 527, 1)
            status = await c.expect("CAMERA_CAPTURE_STATUS", start=start)
            assert status.video_status == 1
            ack, _ = await c.command(100, 2000, 0, 0, 1)  # a photo during video: the stream goes on
            assert ack.result == ACCEPTED
            await asyncio.sleep(0.5)
            assert rig.capture.capturing and len(rig.shots) >= 3
            ack, _ = await c.command(100, 2501)
            assert ack.result == ACCEPTED and not rig.capture.capturing and not rig.detector.enabled

    run(scenario())


def test_malformed_commands_get_error_acks_never_a_crash(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with control_rig(tmp_path) as rig:
            c = rig.client
            nan = float("nan")
            for comp, cmd, params in (
                (100, 512, (nan,)),              # REQUEST_MESSAGE without a message id
                (100, 2000, (0, nan, 1)),        # NaN interval
                (100, 2000, (0, 0.5, 2.5)),      # fractional image count
                (100, 2000, (0, 0.01, 0)),       # interval below the minimum
                (100, 2000, (0, -1, 1)),         # negative interval
                (100, 203, (0, 0, 0, 0, nan)),   # NaN shot
                (191, 31010, (nan,)),            # USER_1 without action
                (191, 31010, (7,)),              # unknown action
                (191, 31010, (2, 9)),            # unknown profile
                (191, 511, (276, 1)),            # 1 MHz message interval
            ):
                ack, _ = await c.command(comp, cmd, *params)
                assert ack.result == DENIED, (cmd, params)
            for comp, cmd in ((100, 4242), (191, 4242), (191, 2000), (101, 31010)):
                ack, _ = await c.command(comp, cmd, 1)
                assert ack.result == UNSUPPORTED, (comp, cmd)
            assert rig.shots == [] and rig.server.counters.bad_params >= 10
            # still serving after all that
            ack, _ = await c.command(100, 512, 259)
            assert ack.result == ACCEPTED

    run(scenario())


def test_messages_for_other_systems_or_components_are_ignored(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with control_rig(tmp_path) as rig:
            c = rig.client
            start = len(c.received)
            c.send(D.MAVLink_command_long_message(42, 100, 2000, 0, 0, 0, 1, 0, 0, 0, 0))  # other system
            c.send(D.MAVLink_command_long_message(1, 150, 2000, 0, 0, 0, 1, 0, 0, 0, 0))   # other component
            c.send(D.MAVLink_param_set_message(42, 191, b"DET_MIN_CONF", 0.9, 9))
            await asyncio.sleep(0.3)
            assert c.of_type("COMMAND_ACK", start) == [] and c.of_type("PARAM_VALUE", start) == []
            assert rig.shots == [] and rig.params.get("DET_MIN_CONF") == DEFAULT_FLOOR
            _ack, _ = await c.command(0, 2000, 0, 0, 1)  # broadcast: handled once, by camera 100
            await asyncio.sleep(0.2)
            acks = [m for m in c.of_type("COMMAND_ACK", start) if m.command == 2000]
            assert len(acks) == 1 and acks[0].get_srcComponent() == 100 and rig.shots == [0]

    run(scenario())


def test_retransmitted_command_is_acked_again_but_runs_once_and_command_int_works(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with control_rig(tmp_path) as rig:
            c = rig.client
            for confirmation in (0, 1, 2):  # the GCS lost our ACK twice and retried
                start = len(c.received)
                c.send(D.MAVLink_command_long_message(1, 100, 2000, confirmation, 0, 0, 1, 0, 0, 0, 0))
                ack = await c.expect("COMMAND_ACK", start=start)
                assert ack.result == ACCEPTED
            await asyncio.sleep(0.1)
            assert rig.shots == [0] and rig.server.counters.retransmissions == 2
            start = len(c.received)
            c.send(D.MAVLink_command_int_message(1, 100, 0, 512, 0, 0, 259, 0, 0, 0, 0, 0, 0))
            ack = await c.expect("COMMAND_ACK", start=start)
            assert ack.command == 512 and ack.result == ACCEPTED
            await c.expect("CAMERA_INFORMATION", start=start)

    run(scenario())


def test_camera_components_must_exist_on_the_link(tmp_path: Path) -> None:
    link = MavlinkLink(LinkSettings(camera_component_ids=(100,), message_rates_hz={}), dialect=D)
    with pytest.raises(ValueError, match=r"control components \[100, 101, 102, 191\] are not all link components"):
        ControlServer(ControlSettings(), link, D, capture=TimedCapture(lambda i, t: None),
                      detector=WarmingDetector(), storage_dir=tmp_path,
                      params=ParameterTable(payload_parameters(ControlSettings(), ReportSettings())))
