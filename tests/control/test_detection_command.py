"""Supervisor (191): detection on/off with warm-up, profiles, state announcements, parameters."""

from __future__ import annotations

import asyncio
import itertools
import json
import time
from pathlib import Path

import pytest

from payload_app.control.detection_state import DetectionState, DetectionStateMachine, next_state
from payload_app.control.parameters import ParameterError, ParameterSpec, ParameterTable, payload_parameters
from payload_app.control.settings import ControlSettings
from payload_app.detect.settings import DetectorSettings
from payload_app.report.settings import ReportSettings
from tests.control.harness import D, WarmingDetector, control_rig

DEFAULT_FLOOR = DetectorSettings().score_threshold  # DET_MIN_CONF's default comes from its owner

ACCEPTED, TEMPORARILY_REJECTED, DENIED, IN_PROGRESS = 0, 1, 2, 5


def test_state_machine_transitions_and_announcements() -> None:
    seen: list[str] = []
    sm = DetectionStateMachine(lambda ch: seen.append(ch.describe()))
    assert sm.update(ready=True, missing=()) is DetectionState.OFF
    sm.request(True)
    assert sm.update(ready=False, missing=()) is DetectionState.WARMING
    assert sm.update(ready=True, missing=()) is DetectionState.ACTIVE
    assert sm.update(ready=True, missing=("thermal",)) is DetectionState.DEGRADED
    assert sm.update(ready=True, missing=("thermal", "telemetry")) is DetectionState.DEGRADED
    assert sm.update(ready=True, missing=()) is DetectionState.ACTIVE
    sm.request(False)
    assert sm.update(ready=True, missing=()) is DetectionState.OFF
    assert seen == ["Detection warming", "Detection active", "Detection degraded: no thermal",
                    "Detection degraded: no thermal, telemetry", "Detection active", "Detection off"]
    assert next_state(False, True, ["event"]) is DetectionState.OFF


def test_user_1_on_warms_up_in_progress_then_accepted_and_statustext_at_most_1_hz(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with control_rig(tmp_path, detector=WarmingDetector(warmup_s=0.6)) as rig:
            c = rig.client
            ack, start = await c.command(191, 31010, 1)
            assert ack.result == IN_PROGRESS and rig.detector.enabled
            again, _ = await c.command(191, 31010, 1)  # repeated while warming: harmless
            assert again.result == IN_PROGRESS
            ack, _ = await c.command(191, 31010, 2, 1)  # profile change while warming
            assert ack.result == TEMPORARILY_REJECTED
            final = await c.expect("COMMAND_ACK", lambda m: m.command == 31010 and m.result == ACCEPTED,
                                   start=start, timeout_s=3)
            assert final.target_system == 255 and final.target_component == 190
            assert rig.server.detection.state is DetectionState.ACTIVE and rig.params.get("DET_ENABLE") == 1
            ack, _ = await c.command(191, 31010, 1)  # already on
            assert ack.result == ACCEPTED
            ack, _ = await c.command(191, 31010, 2, 1)
            assert ack.result == ACCEPTED and rig.detector.profile == 1
            rig.detector.missing = ["thermal"]
            await c.expect("STATUSTEXT", lambda m: "degraded" in m.text, start=start, timeout_s=4)
            rig.detector.missing = []
            while rig.server.detection.state is not DetectionState.ACTIVE:
                await asyncio.sleep(0.02)
            ack, _ = await c.command(191, 31010, 0)
            assert ack.result == ACCEPTED and not rig.detector.enabled
            await c.expect("STATUSTEXT", lambda m: m.text == "Detection off", start=start, timeout_s=6)
            received = zip(c.received, c.rx_times, strict=True)
            texts = [(m.text, t) for m, t in received if m.get_type() == "STATUSTEXT"][-6:]
            assert [t for t, _ in texts] == ["Detection warming", "Detection active", "Detector profile night",
                                            "Detection degraded: no thermal", "Detection active", "Detection off"]
            gaps = [b - a for (_, a), (_, b) in itertools.pairwise(texts)]
            assert min(gaps) >= 0.95  # queued, none lost, never faster than 1 Hz

    asyncio.run(scenario())


def test_parameter_spec_and_table_refuse_bad_values(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="1-16 characters"):
        ParameterSpec("THIS_NAME_IS_TOO_LONG", 0, 0, 1)
    table = ParameterTable(payload_parameters(ControlSettings(), ReportSettings()), tmp_path / "p.json")
    for name, value, msg in (("DET_MIN_CONF", 1.5, "out of range"), ("DET_MIN_CONF", float("nan"), "finite"),
                             ("TRK_CONFIRM_HITS", 2.5, "whole number"), ("NOPE", 1, "unknown parameter")):
        with pytest.raises(ParameterError, match=msg):
            table.set(name, value)
    assert table.get("DET_MIN_CONF") == DEFAULT_FLOOR and not (tmp_path / "p.json").exists()
    (tmp_path / "bad.json").write_text("{not json")
    assert ParameterTable(payload_parameters(ControlSettings(), ReportSettings()), tmp_path / "bad.json").get(
        "DET_MIN_CONF") == DEFAULT_FLOOR  # corrupt file: defaults, no crash
    (tmp_path / "range.json").write_text(json.dumps({"DET_MIN_CONF": 7, "ZZZ": 1, "RPT_RATE_HZ": 4}))
    t2 = ParameterTable(payload_parameters(ControlSettings(), ReportSettings()), tmp_path / "range.json")
    assert t2.get("DET_MIN_CONF") == DEFAULT_FLOOR and t2.get("RPT_RATE_HZ") == 4


def test_param_list_set_refuse_and_persist_across_restart(tmp_path: Path) -> None:
    async def session(expect_persisted: bool) -> None:
        async with control_rig(tmp_path) as rig:
            c = rig.client
            start = len(c.received)
            c.send(D.MAVLink_param_request_list_message(1, 191))
            await c.expect("PARAM_VALUE", lambda m: m.param_index == m.param_count - 1, start=start)
            values = {m.param_id: m for m in c.of_type("PARAM_VALUE", start)}
            assert set(values) == {"DET_ENABLE", "DET_MIN_CONF", "TRK_CONFIRM_HITS", "RPT_RATE_HZ", "ADSB_MIRROR"}
            assert all(m.param_type == 9 and m.param_count == 5 for m in values.values())  # all REAL32
            if expect_persisted:
                assert values["DET_MIN_CONF"].param_value == pytest.approx(0.65)
                assert values["TRK_CONFIRM_HITS"].param_value == 4
                return
            start = len(c.received)
            c.send(D.MAVLink_param_set_message(1, 191, b"DET_MIN_CONF", 0.65, 9))
            echo = await c.expect("PARAM_VALUE", lambda m: m.param_id == "DET_MIN_CONF", start=start)
            assert echo.param_value == pytest.approx(0.65)
            start = len(c.received)
            c.send(D.MAVLink_param_set_message(1, 191, b"DET_MIN_CONF", 3.0, 9))  # out of range
            echo = await c.expect("PARAM_VALUE", lambda m: m.param_id == "DET_MIN_CONF", start=start)
            assert echo.param_value == pytest.approx(0.65)  # refused: current value echoed
            c.send(D.MAVLink_param_set_message(1, 191, b"TRK_CONFIRM_HITS", 4.0, 9))
            start = len(c.received)
            c.send(D.MAVLink_param_request_read_message(1, 191, b"TRK_CONFIRM_HITS", -1))
            read = await c.expect("PARAM_VALUE", lambda m: m.param_id == "TRK_CONFIRM_HITS", start=start)
            assert read.param_value == 4 and rig.server.param_protocol.refused == 1

    asyncio.run(session(expect_persisted=False))
    assert json.loads((tmp_path / "parameters.json").read_text())["DET_MIN_CONF"] == pytest.approx(0.65)
    asyncio.run(session(expect_persisted=True))  # a "reboot": new link, new server, same state dir


def test_det_enable_parameter_switches_detection(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with control_rig(tmp_path) as rig:
            c = rig.client
            c.send(D.MAVLink_param_set_message(1, 191, b"DET_ENABLE", 1.0, 9))
            deadline = time.monotonic() + 2
            while rig.server.detection.state is not DetectionState.ACTIVE and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
            assert rig.detector.enabled and rig.server.detection.state is DetectionState.ACTIVE

    asyncio.run(scenario())


def test_queued_statustext_is_sent_before_close(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with control_rig(tmp_path) as rig:
            rig.server.announce("first")
            rig.server.announce("payload stopping")
            await asyncio.sleep(0.2)
            await rig.server.close()  # the second text waits for its 1 Hz slot, then goes out
            await asyncio.sleep(0.1)
            texts = [m.text for m in rig.client.of_type("STATUSTEXT")]
            assert texts == ["first", "payload stopping"]

    asyncio.run(scenario())


def test_switching_off_while_warming_ends_the_pending_command_with_failed(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with control_rig(tmp_path, detector=WarmingDetector(warmup_s=30.0)) as rig:
            c = rig.client
            ack, start = await c.command(191, 31010, 1)
            assert ack.result == IN_PROGRESS
            ack, _ = await c.command(191, 31010, 0)
            assert ack.result == ACCEPTED
            final = await c.expect("COMMAND_ACK", lambda m: m.command == 31010 and m.result == 4, start=start)
            assert final.target_component == 190

    asyncio.run(scenario())
