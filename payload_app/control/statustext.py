"""STATUSTEXT outbox: queued, rate-limited to at most one message per interval (<= 1 Hz), not lost.

Texts wait in a bounded FIFO; when it overflows the oldest is dropped and counted (``dropped``).
:meth:`StatusTextOutbox.pump` is called periodically (the control tick) and sends at most one
text per ``min_interval_s``.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType

from payload_app.mavlink.protocols import MessageLink
from payload_app.report.encoders import statustext

SEVERITY_INFO = 6
SEVERITY_NOTICE = 5
SEVERITY_WARNING = 4


@dataclass(frozen=True)
class _Text:
    text: str
    severity: int


class StatusTextOutbox:
    """Rate-limited STATUSTEXT sender from one component."""

    def __init__(
        self, link: MessageLink, dialect: ModuleType, *, component_id: int, min_interval_s: float = 1.0,
        max_queued: int = 64, clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if min_interval_s < 1.0:
            raise ValueError(f"min_interval_s {min_interval_s!r}: STATUSTEXT must not exceed 1 Hz (>= 1.0 s)")
        self._link = link
        self._dialect = dialect
        self._component_id = component_id
        self._min_interval_s = min_interval_s
        self._queue: deque[_Text] = deque(maxlen=max_queued)
        self._clock = clock
        self._last_sent_s: float | None = None
        self._chunk_id = 0
        self.sent = 0
        self.dropped = 0

    def post(self, text: str, severity: int = SEVERITY_INFO) -> None:
        """Queue ``text`` (any length; long texts are sent in 50-character chunks)."""
        if len(self._queue) == self._queue.maxlen:
            self.dropped += 1
        self._queue.append(_Text(text, severity))

    @property
    def pending(self) -> int:
        return len(self._queue)

    def pump(self) -> bool:
        """Send the next queued text if the rate limit allows; True when one was sent."""
        if not self._queue:
            return False
        now = self._clock()
        if self._last_sent_s is not None and now - self._last_sent_s < self._min_interval_s:
            return False
        item = self._queue.popleft()
        self._chunk_id = self._chunk_id % 65535 + 1
        for msg in statustext(self._dialect, item.text, severity=item.severity, chunk_id=self._chunk_id):
            self._link.send(msg, component_id=self._component_id)
        self._last_sent_s = now
        self.sent += 1
        return True
