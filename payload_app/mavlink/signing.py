"""MAVLink 2 message signing: key files and setup of pymavlink ``MAVLink`` objects.

A key file holds the 32-byte secret either raw (exactly 32 bytes) or as 64 hex digits
(whitespace ignored). Timestamps are MAVLink's: units of 10 us since 2015-01-01 00:00 UTC.
"""

from __future__ import annotations

import string
import time
from pathlib import Path
from typing import Any

SIGNING_EPOCH_UNIX_S = 1420070400
"""2015-01-01T00:00:00Z, the origin of MAVLink signing timestamps."""

KEY_LEN = 32


def read_key_file(path: str | Path) -> bytes:
    """Read a 32-byte signing key (raw or hex); ``ValueError`` names the file and what is allowed."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ValueError(f"signing key file {p}: cannot read: {exc.strerror or exc}") from None
    if len(raw) == KEY_LEN:
        return raw
    text = "".join(raw.decode("ascii", errors="replace").split())
    if len(text) == 2 * KEY_LEN and all(c in string.hexdigits for c in text):
        return bytes.fromhex(text)
    raise ValueError(
        f"signing key file {p}: got {len(raw)} bytes; allowed: exactly {KEY_LEN} raw bytes or {2 * KEY_LEN} hex digits"
    )


def signing_timestamp_now() -> int:
    """Current MAVLink signing timestamp (10 us units since 2015-01-01 UTC)."""
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)


def enable_signing(mav: Any, key: bytes, *, link_id: int = 0, sign_outgoing: bool = True) -> None:
    """Sign outgoing packets of ``mav`` and reject unsigned or badly signed incoming ones.

    Mirrors ``mavutil.mavfile.setup_signing`` for a bare dialect ``MAVLink`` object, with no
    ``allow_unsigned_callback`` (so every unsigned packet is rejected).
    """
    if len(key) != KEY_LEN:
        raise ValueError(f"signing key must be {KEY_LEN} bytes, got {len(key)}")
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = sign_outgoing
    mav.signing.link_id = link_id
    mav.signing.timestamp = signing_timestamp_now()
    mav.signing.allow_unsigned_callback = None
    _keep_stream_timestamps_on_bad_signature(mav)


def _keep_stream_timestamps_on_bad_signature(mav: Any) -> None:
    """pymavlink records a stream's timestamp before it checks the signature, so one forged
    packet with a future timestamp would make every later genuine packet of that stream look
    replayed. Undo the record when the signature does not verify."""
    original = mav.check_signature

    def check_signature(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        stream = (msgbuf[-13], src_system, src_component)
        before = mav.signing.stream_timestamps.get(stream)
        ok = bool(original(msgbuf, src_system, src_component))
        if not ok:
            if before is None:
                mav.signing.stream_timestamps.pop(stream, None)
            else:
                mav.signing.stream_timestamps[stream] = before
        return ok

    mav.check_signature = check_signature
