"""A ground-side pymavlink peer for the SITL tests (``udpout`` to the hub, like a GCS)."""

from __future__ import annotations

import os
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil


class GroundPeer:
    """pymavlink connection to ``udpout:127.0.0.1:port`` as system 255 (a GCS)."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=255, source_component=190, dialect="common"
        )
        self.mav = self.conn.mav
        self.mav.heartbeat_send(6, 8, 0, 0, 0)  # GCS heartbeat: registers us with the hub

    def drain(self) -> None:
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def collect(self, seconds: float) -> list[tuple[float, Any]]:
        """Every message received in the next ``seconds``, with its arrival ``time.monotonic()``."""
        out: list[tuple[float, Any]] = []
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            msg = self.conn.recv_match(blocking=True, timeout=min(left, 0.05))
            if msg is not None and msg.get_type() != "BAD_DATA":
                out.append((time.monotonic(), msg))
        return out

    def count(self, seconds: float) -> Counter[str]:
        return Counter(m.get_type() for _, m in self.collect(seconds))

    def wait_for(self, kind: str, timeout_s: float = 2.0, where: Callable[[Any], bool] | None = None) -> Any:
        """The next ``kind`` message satisfying ``where`` within ``timeout_s``, else None."""
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            msg = self.conn.recv_match(type=kind, blocking=True, timeout=left)
            if msg is not None and (where is None or where(msg)):
                return msg
        return None

    def command(self, command: int, *params: float, target_system: int = 1) -> Any:
        """Send COMMAND_LONG to (``target_system``, 1) and return its COMMAND_ACK (or None)."""
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.mav.command_long_send(target_system, 1, command, 0, *p)
        return self.wait_for("COMMAND_ACK", 1.5, lambda m: m.command == command)

    def close(self) -> None:
        self.conn.close()
