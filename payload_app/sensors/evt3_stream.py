"""Reading Prophesee EVT 3.0 streams: the optional ``%`` text header, then 16-bit words.

Decoding is done by the ``evt3`` package (bit-exact, stateful across chunks, unwraps the 24-bit
microsecond time base); this module only finds the header, reads chunks with a timeout from
files, FIFOs and pipes, and hands the words to ``evt3.Decoder``. Note that the decoder drops
events that precede the first EVT_TIME_HIGH word (no time reference yet), as Prophesee's own
decoders do.

Header (Metavision ``.raw``): lines beginning with ``%``, ended by ``% end``, e.g.::

    % evt 3.0
    % format EVT3;height=480;width=640
    % geometry 640x480
    % end
"""

from __future__ import annotations

import os
import re
import select
import stat
from dataclasses import dataclass, field
from typing import BinaryIO

import evt3
import numpy as np

from payload_app.sensors.events import EventArrays

_HEADER_END = b"% end"
_MAX_HEADER_BYTES = 64 * 1024


class Evt3FormatError(ValueError):
    """The stream is not EVT 3.0 (e.g. the header names another format) or the header is malformed."""


@dataclass(frozen=True)
class Evt3Header:
    """Parsed header: sensor geometry in pixels and all ``key value`` lines."""

    width_px: int
    height_px: int
    fields: dict[str, str] = field(default_factory=dict)


def parse_header(lines: list[str], default_size_wh: tuple[int, int]) -> Evt3Header:
    """Parse header lines (without the leading ``% ``); geometry falls back to ``default_size_wh``."""
    fields: dict[str, str] = {}
    for line in lines:
        key, _, value = line.strip().partition(" ")
        if key and key != "end":
            fields[key] = value.strip()
    width, height = default_size_wh
    if "geometry" in fields:
        m = re.fullmatch(r"(\d+)\s*x\s*(\d+)", fields["geometry"])
        if not m:
            raise Evt3FormatError(f"header geometry {fields['geometry']!r} is not WIDTHxHEIGHT")
        width, height = int(m.group(1)), int(m.group(2))
    if "format" in fields:
        name, *params = fields["format"].split(";")
        if name.strip().upper() != "EVT3":
            raise Evt3FormatError(f"header format {name!r} is not supported; only EVT3 is")
        kv = dict(p.split("=", 1) for p in params if "=" in p)
        width = int(kv.get("width", width))
        height = int(kv.get("height", height))
    if "evt" in fields and fields["evt"] not in ("3.0", "3"):
        raise Evt3FormatError(f"header 'evt {fields['evt']}' is not supported; only EVT 3.0 is")
    return Evt3Header(width, height, fields)


def split_header(data: bytes) -> tuple[list[str] | None, bytes]:
    """Split leading ``%`` lines from ``data``: ``(lines, rest)``; ``lines`` is None if incomplete.

    The header ends at a ``% end`` line, or at the first line that does not start with ``%``
    (older recordings have no ``% end``).
    """
    lines: list[str] = []
    pos = 0
    while pos < len(data) and data[pos : pos + 1] == b"%":
        nl = data.find(b"\n", pos)
        if nl < 0:
            return None, data  # header line not complete yet
        raw = data[pos:nl].rstrip(b"\r")
        pos = nl + 1
        lines.append(raw[1:].decode("ascii", errors="replace").strip())
        if raw.strip() == _HEADER_END:
            break
    return lines, data[pos:]


class Evt3Reader:
    """Incremental EVT 3.0 decoding from a binary stream (regular file, FIFO, pipe, socket file).

    ``read_batch(timeout_s)`` returns the next decoded :class:`EventArrays` (possibly empty when
    a chunk held only time words), ``None`` when nothing arrived within ``timeout_s`` (streams
    only; regular files never wait), and raises ``EOFError`` at the end of the stream.
    Sensor time ``t_us`` is the decoder's unwrapped microsecond count.
    """

    def __init__(
        self, stream: BinaryIO, *, default_size_wh: tuple[int, int] = (640, 480), chunk_bytes: int = 65536
    ) -> None:
        self._stream = stream
        self._chunk_bytes = chunk_bytes
        self._default_size = default_size_wh
        self._pending = b""
        self._header_done = False
        self.header: Evt3Header | None = None
        self._decoder: evt3.Decoder | None = None
        try:
            self._fd: int | None = stream.fileno()
            self._waitable = not stat.S_ISREG(os.fstat(self._fd).st_mode)
        except (AttributeError, OSError, ValueError):
            self._fd, self._waitable = None, False

    @property
    def is_live(self) -> bool:
        """True for a FIFO, pipe, socket or device (data arrives over time), False for a regular file."""
        return self._waitable

    @property
    def size_wh(self) -> tuple[int, int]:
        """Sensor (width, height) in pixels (from the header, else the default)."""
        return (self.header.width_px, self.header.height_px) if self.header else self._default_size

    def _read_chunk(self, timeout_s: float) -> bytes | None:
        if self._waitable and self._fd is not None:
            ready, _, _ = select.select([self._fd], [], [], timeout_s)
            if not ready:
                return None
            return os.read(self._fd, self._chunk_bytes)
        return self._stream.read(self._chunk_bytes) or b""

    def read_batch(self, timeout_s: float) -> EventArrays | None:
        chunk = self._read_chunk(timeout_s)
        if chunk is None:
            return None
        if chunk == b"":
            raise EOFError("EVT 3.0 stream ended")
        if not self._header_done:
            data = self._pending + chunk
            lines, rest = split_header(data)
            if lines is None:
                if len(data) > _MAX_HEADER_BYTES:
                    raise Evt3FormatError(f"header longer than {_MAX_HEADER_BYTES} bytes without a line end")
                self._pending = data
                return EventArrays.empty()
            self._pending = b""
            self._header_done = True
            self.header = parse_header(lines, self._default_size) if lines else None
            width, height = self.size_wh
            self._decoder = evt3.Decoder(sensor_width=width, sensor_height=height)
            chunk = rest
        assert self._decoder is not None
        events = self._decoder.feed(chunk)
        return EventArrays(
            np.asarray(events.x), np.asarray(events.y), np.asarray(events.p), np.asarray(events.t, np.int64)
        )
