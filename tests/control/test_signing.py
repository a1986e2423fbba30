"""With signing configured, unsigned or wrongly signed commands and PARAM_SET are refused and counted."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from payload_app.detect.settings import DetectorSettings
from tests.control.harness import D, control_rig

DEFAULT_FLOOR = DetectorSettings().score_threshold  # DET_MIN_CONF's default comes from its owner

KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))


def _key_file(tmp_path: Path) -> Path:
    path = tmp_path / "signing.key"
    path.write_bytes(KEY)
    return path


def test_unsigned_and_wrongly_signed_commands_are_refused_and_counted(tmp_path: Path) -> None:
    async def scenario() -> None:
        key_file = _key_file(tmp_path)
        async with control_rig(tmp_path, key_file=key_file, client_key=KEY) as good:
            ack, _ = await good.client.command(100, 2000, 0, 0, 1)
            assert ack.result == 0 and ack.get_signed() and good.shots == [0]
            for key in (None, WRONG_KEY):
                from tests.control.harness import GcsClient

                bad = await GcsClient(good.client.port, key=key).start()
                try:
                    bad.send(D.MAVLink_command_long_message(1, 100, 2000, 0, 0, 0, 1, 0, 0, 0, 0))
                    bad.send(D.MAVLink_param_set_message(1, 191, b"DET_MIN_CONF", 0.9, 9))
                    await asyncio.sleep(0.3)
                    assert bad.of_type("COMMAND_ACK") == []
                finally:
                    bad.close()
            health = good.link.health()
            assert health.unsigned_dropped >= 2 and health.bad_signature >= 2
            assert good.shots == [0] and good.params.get("DET_MIN_CONF") == DEFAULT_FLOOR

    asyncio.run(scenario())


def test_control_refuses_unsigned_commands_itself_when_signing_is_required(tmp_path: Path) -> None:
    """Defence in depth: even if a link delivered an unsigned command, control refuses it."""

    async def scenario() -> None:
        async with control_rig(tmp_path) as rig:
            rig.server._require_signed = True  # a link that lets unsigned traffic through
            ack, start = await rig.client.command(100, 2000, 0, 0, 1)
            assert ack.result == 2 and rig.shots == []
            rig.client.send(D.MAVLink_param_set_message(1, 191, b"DET_MIN_CONF", 0.9, 9))
            echo = await rig.client.expect("PARAM_VALUE", start=start)
            assert echo.param_value == pytest.approx(DEFAULT_FLOOR) and rig.params.get("DET_MIN_CONF") == DEFAULT_FLOOR
            assert rig.server.counters.unsigned_refused == 2

    asyncio.run(scenario())
