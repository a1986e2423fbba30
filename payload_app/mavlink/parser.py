"""Robust MAVLink packet parsing with error accounting.

Wraps a dialect's ``MAVLink`` parser in pymavlink's ``robust_parsing`` mode, so that garbage,
bad CRCs, truncated packets and signature failures come back as counted events instead of
exceptions. For datagram transports call :meth:`PacketParser.end_datagram` after each datagram:
a packet never spans datagrams, so a leftover partial packet is counted as truncated and
discarded instead of corrupting the next datagram.

With signing on (the ``MAVLink`` object holds a secret key), only authenticated packets come
out: pymavlink returns a message id it does not know (``MAVLink_unknown``) before it checks the
CRC or the signature, so such packets are dropped and counted (``unknown_dropped``) instead of
being passed on to the tlog or to ``"*"`` subscribers.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from types import ModuleType
from typing import Any

_log = logging.getLogger(__name__)

_MAVLINK_IFLAG_SIGNED = 0x01


@dataclass
class ParserCounters:
    """Running counts of what the parser saw (mutable, owned by one :class:`PacketParser`)."""

    packets: int = 0
    """Packets passed on: known ids with a valid CRC (and signature, with signing on), and
    unknown ids without signing."""
    garbage_bytes: int = 0
    """Bytes skipped while looking for a start-of-packet marker."""
    bad_crc: int = 0
    truncated: int = 0
    """Partial packets left at the end of a datagram, or invalid lengths."""
    unknown_ids: int = 0
    """Packets with a message id the dialect does not define (CRC cannot be checked)."""
    unknown_dropped: int = 0
    """Unknown-id packets dropped because signing is on (their signature cannot be checked)."""
    unsigned_dropped: int = 0
    """Unsigned packets rejected because signing is required."""
    bad_signature: int = 0
    """Signed packets whose signature or timestamp did not verify."""
    other_errors: int = 0


class PacketParser:
    """Turn received bytes into decoded messages, never raising on bad input.

    ``mav`` is a dialect ``MAVLink`` instance (it holds the signing state when signing is on).
    """

    def __init__(self, dialect: ModuleType, mav: Any | None = None) -> None:
        self._dialect = dialect
        self.mav = mav if mav is not None else dialect.MAVLink(None)
        self.mav.robust_parsing = True
        self.counters = ParserCounters()

    def feed(self, data: bytes) -> list[Any]:
        """Parse ``data`` (any length); return the good messages in arrival order."""
        out: list[Any] = []
        try:
            msgs = self.mav.parse_buffer(data)
        except Exception as exc:  # pymavlink raising despite robust mode: count and resync
            self.counters.other_errors += 1
            _log.debug("parser error %s; buffer reset", exc)
            self._reset()
            return out
        for msg in msgs or ():
            msg_type = msg.get_type()
            if msg_type == "BAD_DATA":
                self._count_bad(msg)
                continue
            if msg_type.startswith("UNKNOWN_"):
                self.counters.unknown_ids += 1
                if self.mav.signing.secret_key is not None:
                    self.counters.unknown_dropped += 1
                    continue
            self.counters.packets += 1
            out.append(msg)
        return out

    def end_datagram(self) -> None:
        """Discard a partial packet left over at the end of a datagram (counted as truncated)."""
        if self.mav.buf_len() > 0:
            self.counters.truncated += 1
            self._reset()

    def _reset(self) -> None:
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = self._dialect.HEADER_LEN_V1 + 2
        self.mav.have_prefix_error = False

    def _count_bad(self, msg: Any) -> None:
        reason = str(getattr(msg, "reason", ""))
        data = bytes(getattr(msg, "data", b""))
        if reason == "Bad prefix":
            self.counters.garbage_bytes += len(data)
        elif "CRC" in reason:
            self.counters.bad_crc += 1
        elif "signature" in reason:
            signed = len(data) > 2 and data[0] == self._dialect.PROTOCOL_MARKER_V2 and data[2] & _MAVLINK_IFLAG_SIGNED
            if signed:
                self.counters.bad_signature += 1
            else:
                self.counters.unsigned_dropped += 1
        elif "length" in reason:
            self.counters.truncated += 1
        else:
            self.counters.other_errors += 1
            _log.debug("bad MAVLink data: %s", reason)
