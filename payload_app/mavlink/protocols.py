"""The MAVLink link as its users see it: a small Protocol that control and reports both import
(so neither imports the other for it). :class:`payload_app.mavlink.link.MavlinkLink` satisfies it;
tests pass small fakes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

MessageCallback = Callable[[Any], None]
"""Receives a decoded pymavlink message (``get_type()``, ``get_srcSystem()``, ``get_signed()``...)."""


@runtime_checkable
class MessageLink(Protocol):
    """The subset of the MAVLink link that control and reports use."""

    @property
    def system_id(self) -> int:
        """The system id we send with (the autopilot's once known)."""
        ...

    @property
    def supervisor_component_id(self) -> int:
        """Our main component (commands, parameters, STATUSTEXT, reports); ``[link]`` owns it."""
        ...

    def subscribe(
        self, msg_type: str, callback: MessageCallback, *, component: int | None = None
    ) -> Callable[[], None]:
        """Call ``callback(msg)`` for every received ``msg_type`` addressed to us; returns the unsubscribe."""
        ...

    def send(self, msg: Any, *, component_id: int | None = None) -> bool:
        """Queue ``msg`` for sending from ``component_id`` (None: the supervisor); False when dropped."""
        ...
