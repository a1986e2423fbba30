"""Small pymavlink peers for the link tests: a fake autopilot over real UDP on 127.0.0.1.

They use pymavlink's bundled ``common`` dialect directly (not our link code), so what they see
is what an outside MAVLink system sees.
"""

from __future__ import annotations

import asyncio
import os
from collections.abc import Callable
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import common as mavcommon

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_TYPE_QUADROTOR = 2


class _Proto(asyncio.DatagramProtocol):
    def __init__(self, peer: UdpPeer) -> None:
        self.peer = peer

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.peer._datagram(data, addr)


class UdpPeer:
    """A MAVLink system on a UDP socket: records what it receives, sends what it is told.

    ``sysid``/``compid`` identify it; ``remote`` is where it sends (learned from the first
    datagram when None). ``on_message`` hooks can answer (e.g. COMMAND_ACK).
    """

    def __init__(self, sysid: int = 1, compid: int = 1, *, port: int = 0, remote: tuple[str, int] | None = None):
        self.sysid, self.compid, self.port, self.remote = sysid, compid, port, remote
        self.mav = mavcommon.MAVLink(None, sysid, compid)
        self.parser = mavcommon.MAVLink(None)
        self.parser.robust_parsing = True
        self.received: list[Any] = []
        self.hooks: list[Callable[[Any], None]] = []
        self.transport: asyncio.DatagramTransport | None = None

    async def start(self) -> UdpPeer:
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(
            lambda: _Proto(self), local_addr=("127.0.0.1", self.port)
        )
        self.port = self.transport.get_extra_info("sockname")[1]
        return self

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()

    def _datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.remote is None:
            self.remote = addr
        for msg in self.parser.parse_buffer(data) or ():
            if msg.get_type() == "BAD_DATA":
                continue
            self.received.append(msg)
            for hook in self.hooks:
                hook(msg)

    def send_raw(self, data: bytes) -> None:
        assert self.transport is not None and self.remote is not None
        self.transport.sendto(data, self.remote)

    def pack(self, msg: Any, mav: Any | None = None) -> bytes:
        mav = mav or self.mav
        buf = bytes(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256
        return buf

    def send(self, msg: Any, mav: Any | None = None) -> None:
        self.send_raw(self.pack(msg, mav))

    def heartbeat(self, autopilot: int = MAV_AUTOPILOT_ARDUPILOTMEGA) -> None:
        self.send(mavcommon.MAVLink_heartbeat_message(MAV_TYPE_QUADROTOR, autopilot, 0, 0, 4, 3))

    def of_type(self, msg_type: str) -> list[Any]:
        return [m for m in self.received if m.get_type() == msg_type]


class FakeAutopilot(UdpPeer):
    """Heartbeats at ``heartbeat_hz`` while ``alive``; acks every COMMAND_LONG addressed to it
    with ``ack_result`` (``None``: stay silent), skipping the first ``ignore_first`` attempts."""

    def __init__(self, sysid: int = 1, *, heartbeat_hz: float = 10.0, **kw: Any) -> None:
        super().__init__(sysid, 1, **kw)
        self.heartbeat_hz = heartbeat_hz
        self.alive = True
        self.ack_result: int | None = 0
        self.ignore_first = 0
        self.commands: list[Any] = []
        self.hooks.append(self._on_command)
        self._task: asyncio.Task[None] | None = None

    async def start(self) -> FakeAutopilot:
        await super().start()
        self._task = asyncio.create_task(self._beat())
        return self

    def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
        super().close()

    async def _beat(self) -> None:
        while True:
            if self.alive and self.remote is not None:
                self.heartbeat()
            await asyncio.sleep(1.0 / self.heartbeat_hz)

    def _on_command(self, msg: Any) -> None:
        if msg.get_type() != "COMMAND_LONG" or msg.target_system != self.sysid or msg.target_component != 1:
            return
        self.commands.append(msg)
        attempts = sum(1 for c in self.commands if c.command == msg.command)
        if self.ack_result is None or attempts <= self.ignore_first:
            return
        ack = mavcommon.MAVLink_command_ack_message(
            msg.command, self.ack_result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self.send(ack)


async def wait_for(predicate: Callable[[], bool], timeout_s: float, step_s: float = 0.01) -> bool:
    """Poll ``predicate`` until true or ``timeout_s`` passed; return its last value."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not predicate():
        if loop.time() > deadline:
            return False
        await asyncio.sleep(step_s)
    return True
