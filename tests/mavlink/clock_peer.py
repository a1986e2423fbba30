"""A fake autopilot with its own boot clock that answers TIMESYNC over real UDP, adding one-way
delays (uniform ``delay_ms +- jitter_ms`` on the way in and on the way out) and random loss.

It runs in its own thread with a blocking socket so that its timing does not depend on the
event loop under test. Its boot clock is ``time.monotonic_ns() - origin_ns``: the true offset
the time sync must find is ``origin_ns``; :meth:`reboot` restarts the clock at zero.
"""

from __future__ import annotations

import heapq
import itertools
import random
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from tests.mavlink.peers import MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_TYPE_QUADROTOR, mavcommon


class JitteryClockAutopilot(threading.Thread):
    def __init__(
        self,
        *,
        sysid: int = 1,
        origin_ns: int | None = None,
        delay_ms: float = 5.0,
        jitter_ms: float = 2.0,
        loss: float = 0.05,
        seed: int = 0,
    ) -> None:
        super().__init__(name="jittery-autopilot", daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = int(self.sock.getsockname()[1])
        self.mav = mavcommon.MAVLink(None, sysid, 1)
        self.parser = mavcommon.MAVLink(None)
        self.parser.robust_parsing = True
        self.origin_ns = time.monotonic_ns() - 123_456_789_012 if origin_ns is None else origin_ns
        self.delay_ms, self.jitter_ms, self.loss = delay_ms, jitter_ms, loss
        self.rng = random.Random(seed)
        self.remote: tuple[str, int] | None = None
        self.answered = 0
        self._events: list[tuple[int, int, Callable[[], None]]] = []
        self._seq = itertools.count()
        self._halt = threading.Event()
        self._lock = threading.Lock()

    # clock
    def boot_ns(self) -> int:
        return time.monotonic_ns() - self.origin_ns

    def reboot(self) -> None:
        with self._lock:
            self.origin_ns = time.monotonic_ns()

    # scheduling
    def _at(self, due_ns: int, action: Callable[[], None]) -> None:
        heapq.heappush(self._events, (due_ns, next(self._seq), action))

    def _one_way_ns(self) -> int:
        return int((self.delay_ms + self.rng.uniform(-self.jitter_ms, self.jitter_ms)) * 1e6)

    def _send(self, msg: Any) -> None:
        if self.remote is None:
            return
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(buf, self.remote)

    def _heartbeat(self) -> None:
        self._send(mavcommon.MAVLink_heartbeat_message(MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3))
        self._at(time.monotonic_ns() + 100_000_000, self._heartbeat)

    def _on_request(self, ts1: int) -> None:
        if self.rng.random() < self.loss:  # lost on the way in
            return
        lost_out = self.rng.random() < self.loss
        d_in, d_out = self._one_way_ns(), self._one_way_ns()

        def stamp() -> None:
            with self._lock:
                tc1 = self.boot_ns()
            if not lost_out:
                self._at(time.monotonic_ns() + d_out, lambda: self._reply(tc1, ts1))

        self._at(time.monotonic_ns() + d_in, stamp)

    def _reply(self, tc1: int, ts1: int) -> None:
        self.answered += 1
        self._send(mavcommon.MAVLink_timesync_message(tc1, ts1))

    def run(self) -> None:
        self._at(time.monotonic_ns(), self._heartbeat)
        while not self._halt.is_set():
            now = time.monotonic_ns()
            while self._events and self._events[0][0] <= now:
                _, _, action = heapq.heappop(self._events)
                action()
            timeout_s = 0.05 if not self._events else max(0.0, (self._events[0][0] - time.monotonic_ns()) / 1e9)
            self.sock.settimeout(max(timeout_s, 1e-4))
            try:
                data, addr = self.sock.recvfrom(4096)
            except TimeoutError:
                continue
            except OSError:
                break
            self.remote = addr
            for msg in self.parser.parse_buffer(data) or ():
                if msg.get_type() == "TIMESYNC" and msg.tc1 == 0:
                    self._on_request(int(msg.ts1))

    def stop(self) -> None:
        self._halt.set()
        self.join(2.0)
        self.sock.close()
