"""Message dispatch to subscribers, with MAVLink addressing rules and isolated callbacks.

A message carrying ``target_system``/``target_component`` is delivered only when it is
addressed to us: target system 0 (broadcast) or our system id, and target component 0 or one
of our components (or exactly the subscriber's ``component`` when it gave one). Messages without
target fields (telemetry) reach every subscriber of their type. ``promiscuous`` subscribers see
everything. An exception in a callback is logged and counted; it never reaches the receiver.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

_log = logging.getLogger(__name__)

ALL_TYPES = "*"
"""``msg_type`` that subscribes to every message type."""

Callback = Callable[[Any], None]


@dataclass(frozen=True, eq=False)
class _Subscription:
    msg_type: str
    callback: Callback
    component: int | None
    promiscuous: bool


class Dispatcher:
    """Routes decoded messages to callbacks by type and addressing."""

    def __init__(self, own_components: Iterable[int], own_system: int) -> None:
        self.own_components = frozenset(own_components)
        self.own_system = own_system
        self.callback_errors = 0
        self.misaddressed = 0
        """Messages addressed to another system or component (not delivered to normal subscribers)."""
        self.dispatched = 0
        self._subs: dict[str, tuple[_Subscription, ...]] = {}

    def subscribe(
        self, msg_type: str, callback: Callback, *, component: int | None = None, promiscuous: bool = False
    ) -> Callable[[], None]:
        """Call ``callback(msg)`` for each ``msg_type`` message (``"*"``: all types) addressed to us.

        ``component``: only messages for that component id (or broadcast, or untargeted);
        ``None``: any of our components. Returns a function that unsubscribes (idempotent).
        """
        if not isinstance(msg_type, str) or not msg_type:
            raise ValueError(f"msg_type must be a MAVLink message name like 'HEARTBEAT' or '*', got {msg_type!r}")
        if component is not None and not 0 <= component <= 255:
            raise ValueError(f"component must be 0..255 or None, got {component!r}")
        key = msg_type.upper() if msg_type != ALL_TYPES else ALL_TYPES
        sub = _Subscription(key, callback, component, promiscuous)
        self._subs[key] = (*self._subs.get(key, ()), sub)

        def unsubscribe() -> None:
            current = self._subs.get(key, ())
            if sub in current:
                remaining = tuple(s for s in current if s is not sub)
                if remaining:
                    self._subs[key] = remaining
                else:
                    del self._subs[key]

        return unsubscribe

    def is_for_us(self, msg: Any) -> bool:
        """True when ``msg`` is untargeted or addressed to our system and one of our components."""
        target_system = getattr(msg, "target_system", None)
        if target_system is not None and target_system not in (0, self.own_system):
            return False
        target_component = getattr(msg, "target_component", None)
        return target_component is None or target_component == 0 or target_component in self.own_components

    @staticmethod
    def _wants(sub: _Subscription, msg: Any) -> bool:
        if sub.component is None:
            return True
        target_component = getattr(msg, "target_component", None)
        return target_component is None or target_component in (0, sub.component)

    def dispatch(self, msg: Any) -> int:
        """Deliver ``msg``; return how many callbacks received it."""
        subs = self._subs.get(msg.get_type(), ()) + self._subs.get(ALL_TYPES, ())
        for_us = self.is_for_us(msg)
        if not for_us:
            self.misaddressed += 1
        delivered = 0
        for sub in subs:
            if not (sub.promiscuous or (for_us and self._wants(sub, msg))):
                continue
            delivered += 1
            try:
                sub.callback(msg)
            except Exception:
                self.callback_errors += 1
                _log.exception("MAVLink callback %r failed on %s", sub.callback, msg.get_type())
        self.dispatched += delivered
        return delivered
