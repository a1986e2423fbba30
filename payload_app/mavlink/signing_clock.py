"""The clock of MAVLink 2 signing timestamps: following the wall clock, never going back.

pymavlink stamps each signed packet with ``mav.signing.timestamp`` and adds 1 (10 us); left
alone, the timestamp is the one set at start plus the packets sent, so after a minute a freshly
started receiver (which rejects new streams more than 60 s behind its own clock) refuses every
packet. :class:`SigningClock` therefore sets, before each send,

    timestamp = max(own (already +1 per packet), now, last received, persisted)

where *last received* is the newest timestamp of a verified signed packet (pymavlink keeps it
in the receiving ``MAVLink`` object) and *persisted* is the value saved in the state directory
by the previous run plus a margin (see :data:`RESTART_MARGIN_TICKS`), so a restart with a clock
that is behind (no RTC, no GNSS yet) never reuses timestamps a receiver has already seen.

A timestamp before 2015-01-01 (a Jetson without RTC boots in 1970) cannot be packed at all;
until some source gives a plausible time (the clock, a persisted value or a verified received
packet) packets go out unsigned and the link says so once; signing resumes, logged, as soon as
one does.

Units: signing ticks are MAVLink's, 10 us since 2015-01-01 00:00 UTC (:data:`SIGNING_EPOCH_UNIX_S`).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from payload_app.atomic_file import write_json_atomic
from payload_app.mavlink.signing import SIGNING_EPOCH_UNIX_S

_log = logging.getLogger(__name__)

TICKS_PER_S = 100_000
"""Signing timestamp units per second (10 us each)."""
MAX_TICKS = (1 << 48) - 1
"""Signing timestamps are 48-bit."""
PERSIST_INTERVAL_S = 10.0
"""How often the link saves its latest timestamp (and always when it closes)."""
RESTART_MARGIN_TICKS = int(PERSIST_INTERVAL_S * TICKS_PER_S)
"""Added to a persisted timestamp at start: covers up to 100,000 packets a second sent after the
last save and before a crash."""
TIMESTAMP_FILE_NAME = "mavlink_signing_timestamp.json"
"""File name the service uses inside its state directory."""


def ticks_from_unix_s(t_unix_s: float) -> int:
    """Signing ticks (10 us since 2015-01-01 UTC) of a Unix time in seconds (negative before 2015)."""
    return int((t_unix_s - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S)


def read_timestamp_file(path: Path) -> int | None:
    """The ticks saved in ``path`` (``{"signing_timestamp": ticks}``), or None when absent or
    unusable (logged, never raised)."""
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        _log.warning("signing timestamp file %s unreadable (%s); starting from the clock", path, exc)
        return None
    value = document.get("signing_timestamp") if isinstance(document, dict) else None
    if not isinstance(value, int) or isinstance(value, bool) or not 0 < value <= MAX_TICKS:
        _log.warning("signing timestamp file %s holds no valid signing_timestamp; starting from the clock", path)
        return None
    return value


def write_timestamp_file(path: Path, ticks: int) -> None:
    """Atomically save ``ticks`` in ``path`` (see :func:`read_timestamp_file`); ``OSError`` on failure."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, {"signing_timestamp": ticks, "unit": "10 us since 2015-01-01T00:00:00Z"})


class SigningClock:
    """Chooses the signing timestamp of every outgoing packet (see the module docstring).

    ``rx_mav``: the receiving ``MAVLink`` object (its ``signing.timestamp`` is the newest verified
    received timestamp); ``encoders``: the signing ``MAVLink`` objects, one per component;
    ``timestamp_file``: where the latest timestamp is persisted (None: not persisted);
    ``unix_time_s``: the wall clock (tests drive it).
    """

    def __init__(
        self,
        rx_mav: Any,
        encoders: Iterable[Any],
        *,
        timestamp_file: Path | None = None,
        unix_time_s: Callable[[], float],
    ) -> None:
        self._rx = rx_mav
        self._encoders = tuple(encoders)
        self.timestamp_file = timestamp_file
        self._now = unix_time_s
        saved = read_timestamp_file(timestamp_file) if timestamp_file is not None else None
        self._floor = min(saved + RESTART_MARGIN_TICKS, MAX_TICKS) if saved is not None else 0
        self._persisted = saved or 0
        self.signing = True
        """False while no plausible time is known (packets go out unsigned)."""
        self.unsigned_sent = 0
        """Packets sent unsigned because no plausible time was known."""
        for enc in self._encoders:  # nothing sent yet: start from the saved value (the clock comes at send)
            enc.signing.timestamp = self._floor
        self._rx.signing.timestamp = max(0, self.now_ticks())

    def now_ticks(self) -> int:
        return ticks_from_unix_s(self._now())

    def refresh_receiver(self) -> None:
        """Keep the receiver's own timestamp, against which a new stream may be at most 60 s old,
        no older than the clock (the link calls this at least every 0.1 s and before each send)."""
        now = self.now_ticks()
        if now > self._rx.signing.timestamp:
            self._rx.signing.timestamp = min(now, MAX_TICKS)

    def before_send(self, enc: Any) -> None:
        """Set ``enc``'s next timestamp, or turn its signing off while no plausible time is known."""
        now = self.now_ticks()
        if now > self._rx.signing.timestamp:
            self._rx.signing.timestamp = min(now, MAX_TICKS)
        base = max(now, self._rx.signing.timestamp, self._floor)
        plausible = base > 0
        if plausible != self.signing:
            self.signing = plausible
            if plausible:
                _log.warning("MAVLink signing resumed: the clock (or a peer) gives a plausible time again")
            else:
                _log.warning(
                    "MAVLink signing suspended: the clock reads before 2015-01-01 and no persisted or received "
                    "timestamp is known; sending unsigned until it does"
                )
        if not plausible:
            enc.signing.sign_outgoing = False
            self.unsigned_sent += 1
            return
        enc.signing.sign_outgoing = True
        if base > enc.signing.timestamp:
            enc.signing.timestamp = min(base, MAX_TICKS)

    def latest(self) -> int:
        """The largest timestamp any encoder will use next (ticks)."""
        return max((enc.signing.timestamp for enc in self._encoders), default=0)

    def persist(self) -> None:
        """Save the latest timestamp (no-op without a file or when unchanged); errors are logged."""
        if self.timestamp_file is None:
            return
        latest = self.latest()
        if latest <= 0 or latest == self._persisted:
            return
        try:
            write_timestamp_file(self.timestamp_file, latest)
        except OSError as exc:
            _log.warning("cannot save the signing timestamp to %s: %s", self.timestamp_file, exc)
            return
        self._persisted = latest
