"""systemd notify protocol: one datagram per state change to ``$NOTIFY_SOCKET``.

Implements what the service needs (READY, WATCHDOG, STATUS, STOPPING, EXTEND_TIMEOUT_USEC)
without a dependency: the protocol is a single ``AF_UNIX`` datagram of newline-separated
``KEY=value`` pairs. Abstract socket names start with ``@``. Outside systemd (no
``NOTIFY_SOCKET``) every call is a cheap no-op, so code paths are the same in tests.
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
import time
from typing import Any

log = logging.getLogger(__name__)


class SystemdNotifier:
    """Sends notify messages; never raises and never blocks (a failed or dropped notify is logged once)."""

    def __init__(self, socket_path: str | None = None) -> None:
        path = socket_path if socket_path is not None else os.environ.get("NOTIFY_SOCKET")
        self._address: str | None = None
        if path:
            self._address = "\0" + path[1:] if path.startswith("@") else path
        self._sock: socket.socket | None = None
        self._warned = False

    @property
    def enabled(self) -> bool:
        return self._address is not None

    def notify(self, **fields: str | int) -> bool:
        """``notify(READY=1, STATUS="...")``; returns whether a datagram was sent."""
        if self._address is None:
            return False
        payload = "\n".join(f"{k}={v}" for k, v in fields.items()).encode()
        try:
            if self._sock is None:
                # non-blocking: a manager that stops reading (its queue full) must not stall the
                # service's event loop; that notification is dropped (BlockingIOError below)
                flags = socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK
                self._sock = socket.socket(socket.AF_UNIX, flags)
            self._sock.sendto(payload, self._address)
            return True
        except OSError as exc:
            if not self._warned:
                log.warning("sd_notify to %r failed: %s", self._address, exc)
                self._warned = True
            return False

    def ready(self, status: str) -> bool:
        return self.notify(READY=1, STATUS=status)

    def watchdog(self) -> bool:
        return self.notify(WATCHDOG=1)

    def status(self, status: str) -> bool:
        return self.notify(STATUS=status)

    def stopping(self, status: str = "stopping") -> bool:
        return self.notify(STOPPING=1, STATUS=status)

    def extend_timeout(self, seconds: float) -> bool:
        return self.notify(EXTEND_TIMEOUT_USEC=int(seconds * 1e6))

    def reloading(self) -> bool:
        """RELOADING=1 with the monotonic time, as systemd expects it (ready() ends the reload)."""
        return self.notify(RELOADING=1, MONOTONIC_USEC=time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def watchdog_interval_s() -> float | None:
    """Half the watchdog period systemd asked for (``WATCHDOG_USEC``), or None when off."""
    usec = os.environ.get("WATCHDOG_USEC")
    pid = os.environ.get("WATCHDOG_PID")
    if not usec or (pid and int(pid) != os.getpid()):
        return None
    return int(usec) / 2e6


EXTEND_STEP_S = 30.0
"""Each start-timeout extension asks for this much more time (sent every ``poll_s``)."""


async def await_extending_start(task: asyncio.Future[Any], notifier: SystemdNotifier, max_total_s: float, *,
                                step_s: float = EXTEND_STEP_S, poll_s: float = 5.0) -> Any:
    """Await ``task`` (start-up work), extending systemd's start timeout while it runs, capped.

    Every ``poll_s`` an EXTEND_TIMEOUT_USEC asks for ``step_s`` more, but never past
    ``max_total_s`` after this call: the last extension is shortened to end exactly there and
    none follow, so a start that hangs fails at max(TimeoutStartSec, ``max_total_s``). Returns
    the task's result (its exception propagates).
    """
    t_end = time.monotonic() + max_total_s
    capped = False
    while not task.done():
        remaining_s = t_end - time.monotonic()
        if remaining_s > 0:
            notifier.extend_timeout(min(step_s, remaining_s))
        elif not capped:
            capped = True
            log.warning("start-up still running after %.0f s (service.start_extend_max_s): no more start-timeout "
                        "extensions; systemd's TimeoutStartSec now decides", max_total_s)
        await asyncio.wait({task}, timeout=poll_s)
    return task.result()
