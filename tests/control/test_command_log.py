"""Every command the payload receives is logged with its source, and DO_SET_CAM_TRIGG_DIST needs a distance trigger."""

from __future__ import annotations

import asyncio
from pathlib import Path

from payload_app.control.commands import CommandReply, CommandRequest
from tests.control.harness import control_rig

UNSUPPORTED, DENIED, ACCEPTED = 3, 2, 0


def test_ground_station_commands_are_logged_as_such(tmp_path: Path) -> None:
    logged: list[tuple[int, int, int, str, int]] = []

    def log(req: CommandRequest, component: int, reply: CommandReply, source: str) -> None:
        logged.append((req.command, req.source_system, component, source, int(reply.result)))

    async def run() -> None:
        async with control_rig(tmp_path, command_log=log) as rig:
            ack, _ = await rig.client.command(191, 31010, 1)  # detection on from the ground station
            assert ack.result == ACCEPTED
            ack, _ = await rig.client.command(100, 206, 15.0)  # a software trigger cannot fire by distance
            assert ack.result == UNSUPPORTED

    asyncio.run(run())
    assert logged == [(31010, 255, 191, "ground station", ACCEPTED), (206, 255, 100, "ground station", UNSUPPORTED)]
