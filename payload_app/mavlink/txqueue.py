"""The link's bounded, thread-safe transmit queue with a drop policy."""

from __future__ import annotations

import threading
from collections import deque
from typing import Generic, Literal, TypeVar

T = TypeVar("T")

OverflowPolicy = Literal["drop_oldest", "reject_new"]


class TxQueue(Generic[T]):
    """FIFO of at most ``size`` items. When full, ``drop_oldest`` evicts the oldest item to make
    room and ``reject_new`` refuses the new one; either way :attr:`dropped` counts the loss."""

    def __init__(self, size: int, overflow: OverflowPolicy = "drop_oldest") -> None:
        if size < 1:
            raise ValueError(f"tx queue size must be >= 1, got {size}")
        if overflow not in ("drop_oldest", "reject_new"):
            raise ValueError(f"overflow must be 'drop_oldest' or 'reject_new', got {overflow!r}")
        self.size = size
        self.overflow = overflow
        self.dropped = 0
        self._items: deque[T] = deque()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._items)

    def put(self, item: T) -> bool:
        """Queue ``item``; False when it was refused (``reject_new`` on a full queue)."""
        with self._lock:
            if len(self._items) >= self.size:
                self.dropped += 1
                if self.overflow == "reject_new":
                    return False
                self._items.popleft()
            self._items.append(item)
            return True

    def pop(self) -> T | None:
        """The oldest item, or None when empty."""
        with self._lock:
            return self._items.popleft() if self._items else None
