"""An in-process simulated autopilot clock for benchmarks (``payload-app bench mavlink``): a UDP
endpoint on 127.0.0.1 that heartbeats as an autopilot and answers TIMESYNC after a one-way delay of ``delay_ms +-
jitter_ms`` (uniform) in each direction, losing ``loss`` of the requests and of the replies.

Its boot clock is ``time.monotonic_ns() - origin_ns``, so the offset a time sync must find
is ``origin_ns``.
"""

from __future__ import annotations

import asyncio
import random
import time
from types import ModuleType
from typing import Any

MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_ARDUPILOTMEGA = 3


class SimulatedClockPeer(asyncio.DatagramProtocol):
    """Start with :meth:`open`; the link under test connects with ``udpout:127.0.0.1:<port>``."""

    def __init__(
        self,
        dialect: ModuleType,
        *,
        origin_ns: int,
        delay_ms: float = 5.0,
        jitter_ms: float = 2.0,
        loss: float = 0.05,
        seed: int = 0,
        sysid: int = 1,
    ) -> None:
        self.dialect = dialect
        self.origin_ns = origin_ns
        self.delay_ms, self.jitter_ms, self.loss = delay_ms, jitter_ms, loss
        self.rng = random.Random(seed)
        self.mav = dialect.MAVLink(None, sysid, 1)
        self.parser = dialect.MAVLink(None)
        self.parser.robust_parsing = True
        self.remote: tuple[str, int] | None = None
        self.port = 0
        self._transport: asyncio.DatagramTransport | None = None
        self._beat: asyncio.Task[None] | None = None

    async def open(self) -> SimulatedClockPeer:
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=("127.0.0.1", 0))
        self._transport = transport
        self.port = int(transport.get_extra_info("sockname")[1])
        self._beat = asyncio.create_task(self._heartbeats())
        return self

    def close(self) -> None:
        if self._beat is not None:
            self._beat.cancel()
        if self._transport is not None:
            self._transport.close()

    def boot_ns(self) -> int:
        return time.monotonic_ns() - self.origin_ns

    def _send(self, msg: Any) -> None:
        if self._transport is None or self.remote is None:
            return
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self._transport.sendto(buf, self.remote)

    async def _heartbeats(self) -> None:
        while True:
            beat = self.dialect.MAVLink_heartbeat_message(MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3)
            self._send(beat)
            await asyncio.sleep(0.1)

    def _one_way_s(self) -> float:
        return (self.delay_ms + self.rng.uniform(-self.jitter_ms, self.jitter_ms)) / 1000.0

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        self.remote = (str(addr[0]), int(addr[1]))
        loop = asyncio.get_running_loop()
        for msg in self.parser.parse_buffer(data) or ():
            if msg.get_type() != "TIMESYNC" or msg.tc1 != 0 or self.rng.random() < self.loss:
                continue
            lost_reply = self.rng.random() < self.loss
            ts1, d_in, d_out = int(msg.ts1), self._one_way_s(), self._one_way_s()

            def stamp(ts1: int = ts1, d_out: float = d_out, lost: bool = lost_reply) -> None:
                tc1 = self.boot_ns()
                if not lost:
                    loop.call_later(d_out, self._send, self.dialect.MAVLink_timesync_message(tc1, ts1))

            loop.call_later(d_in, stamp)
