"""Telemetry log (tlog) writer: every packet as an 8-byte big-endian Unix time in microseconds
followed by the raw MAVLink packet, the format pymavlink's ``mavutil.mavlink_connection`` reads."""

from __future__ import annotations

import contextlib
import logging
import struct
import time
from pathlib import Path
from typing import BinaryIO

_log = logging.getLogger(__name__)
_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append-only tlog file; write errors are logged once and disable the log, never raise."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO | None = open(self.path, "ab")  # noqa: SIM115 (closed in close())
        self.packets = 0

    def write(self, packet: bytes, t_unix_us: int | None = None) -> None:
        """Record one raw packet received or sent at ``t_unix_us`` (default: now)."""
        if self._file is None:
            return
        stamp = int(time.time() * 1e6) if t_unix_us is None else t_unix_us
        try:
            self._file.write(_STAMP.pack(stamp) + bytes(packet))
            self.packets += 1
        except OSError as exc:
            _log.error("tlog %s disabled: %s", self.path, exc)
            self._close_quietly()

    def flush(self) -> None:
        if self._file is not None:
            try:
                self._file.flush()
            except OSError as exc:
                _log.error("tlog %s disabled: %s", self.path, exc)
                self._close_quietly()

    def close(self) -> None:
        self.flush()
        self._close_quietly()

    def _close_quietly(self) -> None:
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.close()
            self._file = None
