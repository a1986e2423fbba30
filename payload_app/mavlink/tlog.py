"""Telemetry log (tlog) writer: every packet as an 8-byte big-endian Unix time in microseconds
followed by the raw MAVLink packet, the format pymavlink's ``mavutil.mavlink_connection`` reads.

The log is capped: before a record would take the file past ``max_bytes`` the file is rotated
(``link.tlog`` -> ``link.tlog.1`` -> ... -> ``link.tlog.<keep_files>``, the oldest deleted), so the
log never takes more than ``(keep_files + 1) * max_bytes`` of disk, whatever arrives.
"""

from __future__ import annotations

import contextlib
import logging
import os
import struct
import time
from pathlib import Path
from typing import BinaryIO

_log = logging.getLogger(__name__)
_STAMP = struct.Struct(">Q")

DEFAULT_MAX_BYTES = 64 * 1024 * 1024
DEFAULT_KEEP_FILES = 4


class TlogWriter:
    """Append-only, size-capped tlog file; write errors are logged once and disable the log, never raise.

    ``max_bytes``: largest size of one file; ``keep_files``: rotated files kept besides the
    current one (``path.1`` is the newest).
    """

    def __init__(
        self, path: str | Path, *, max_bytes: int = DEFAULT_MAX_BYTES, keep_files: int = DEFAULT_KEEP_FILES
    ) -> None:
        if max_bytes < 1024:
            raise ValueError(f"tlog max_bytes must be >= 1024, got {max_bytes}")
        if keep_files < 1:
            raise ValueError(f"tlog keep_files must be >= 1, got {keep_files}")
        self.path = Path(path)
        self.max_bytes = max_bytes
        self.keep_files = keep_files
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO | None = open(self.path, "ab")  # noqa: SIM115 (closed in close())
        self._size = self._file.tell()
        self.packets = 0
        self.rotations = 0

    def rotated_path(self, index: int) -> Path:
        """``path.<index>`` (1 = the most recently rotated file)."""
        return self.path.with_name(f"{self.path.name}.{index}")

    def write(self, packet: bytes, t_unix_us: int | None = None) -> None:
        """Record one raw packet received or sent at ``t_unix_us`` (default: now)."""
        if self._file is None:
            return
        stamp = int(time.time() * 1e6) if t_unix_us is None else t_unix_us
        record = _STAMP.pack(stamp) + bytes(packet)
        try:
            if self._size + len(record) > self.max_bytes and self._size > 0:
                self._rotate()
                if self._file is None:
                    return
            self._file.write(record)
            self._size += len(record)
            self.packets += 1
        except OSError as exc:
            _log.error("tlog %s disabled: %s", self.path, exc)
            self._close_quietly()

    def _rotate(self) -> None:
        assert self._file is not None
        self._file.close()
        self._file = None
        for index in range(self.keep_files - 1, 0, -1):
            src = self.rotated_path(index)
            if src.exists():
                os.replace(src, self.rotated_path(index + 1))
        os.replace(self.path, self.rotated_path(1))
        self._file = open(self.path, "ab")  # noqa: SIM115 (closed in close())
        self._size = 0
        self.rotations += 1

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
