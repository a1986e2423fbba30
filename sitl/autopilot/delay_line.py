"""Outgoing-packet impairments: one-way latency with jitter, random loss, order preserved.

A :class:`DelayLine` is the ``file`` of the stub's pymavlink encoder: every packed packet is
``write``-n into it, stamped with the local time it may leave (``now + latency + U(0, jitter)``,
never earlier than the packet before, so UDP order is kept), or dropped with probability
``loss_fraction``. The stub's loop sends what :meth:`pop_due` returns.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np


def check_latency(latency_ms: float, jitter_ms: float) -> None:
    if not 0.0 <= latency_ms <= 10000.0:
        raise ValueError(f"latency_ms={latency_ms}: allowed 0..10000")
    if not 0.0 <= jitter_ms <= 10000.0:
        raise ValueError(f"jitter_ms={jitter_ms}: allowed 0..10000")


def check_loss(fraction: float) -> None:
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"loss fraction={fraction}: allowed 0 <= fraction < 1")


class DelayLine:
    """FIFO of (due ``t_mono_ns``, packet bytes). Not thread-safe: the stub holds its lock."""

    def __init__(
        self, rng: np.random.Generator, latency_ms: float = 0.0, jitter_ms: float = 0.0, loss_fraction: float = 0.0
    ) -> None:
        self._rng = rng
        self._queue: deque[tuple[int, bytes]] = deque()
        self.latency_ms = self.jitter_ms = self.loss_fraction = 0.0
        self.set_latency(latency_ms, jitter_ms)
        self.set_loss(loss_fraction)
        self.accepted = 0
        self.lost = 0

    def set_latency(self, latency_ms: float, jitter_ms: float = 0.0) -> None:
        check_latency(latency_ms, jitter_ms)
        self.latency_ms, self.jitter_ms = float(latency_ms), float(jitter_ms)

    def set_loss(self, fraction: float) -> None:
        check_loss(fraction)
        self.loss_fraction = float(fraction)

    def write(self, packet: bytes) -> None:
        """pymavlink ``file`` interface: queue (or lose) one packed packet."""
        if self.loss_fraction > 0.0 and self._rng.random() < self.loss_fraction:
            self.lost += 1
            return
        delay_ms = self.latency_ms + (self._rng.uniform(0.0, self.jitter_ms) if self.jitter_ms > 0 else 0.0)
        due = time.monotonic_ns() + int(delay_ms * 1e6)
        if self._queue:
            due = max(due, self._queue[-1][0])
        self._queue.append((due, bytes(packet)))
        self.accepted += 1

    def pop_due(self, now_mono_ns: int) -> list[bytes]:
        """Packets whose time has come, oldest first."""
        out: list[bytes] = []
        while self._queue and self._queue[0][0] <= now_mono_ns:
            out.append(self._queue.popleft()[1])
        return out

    @property
    def next_due_mono_ns(self) -> int | None:
        return self._queue[0][0] if self._queue else None

    def clear(self) -> int:
        """Discard everything in flight (a link drop or reboot); returns how many."""
        n = len(self._queue)
        self._queue.clear()
        return n
