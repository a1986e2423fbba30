"""COMMAND_LONG / COMMAND_ACK bookkeeping: results and the futures waiting for them."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Any

MAV_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
    7: "COMMAND_LONG_ONLY",
    8: "COMMAND_INT_ONLY",
    9: "COMMAND_UNSUPPORTED_MAV_FRAME",
}
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5


class CommandTimeout(TimeoutError):
    """No final COMMAND_ACK arrived after all retries."""


@dataclass(frozen=True)
class CommandAck:
    """The final COMMAND_ACK of a command. ``result`` is a MAV_RESULT value."""

    command: int
    result: int
    progress: int
    result_param2: int
    attempts: int
    from_system: int
    from_component: int

    @property
    def accepted(self) -> bool:
        return self.result == MAV_RESULT_ACCEPTED

    @property
    def result_name(self) -> str:
        return MAV_RESULT_NAMES.get(self.result, f"MAV_RESULT_{self.result}")


class PendingCommands:
    """Futures keyed by (target system, target component, command), resolved by COMMAND_ACKs."""

    def __init__(self) -> None:
        self._waiting: dict[tuple[int, int, int], list[asyncio.Future[Any]]] = {}

    def expect(self, target_system: int, target_component: int, command: int) -> asyncio.Future[Any]:
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._waiting.setdefault((target_system, target_component, command), []).append(fut)
        return fut

    def forget(self, target_system: int, target_component: int, command: int, fut: asyncio.Future[Any]) -> None:
        key = (target_system, target_component, command)
        futs = self._waiting.get(key, [])
        if fut in futs:
            futs.remove(fut)
        if not futs:
            self._waiting.pop(key, None)

    def on_ack(self, msg: Any) -> None:
        """Resolve the oldest waiter for this ack: one that targeted the acking component, else
        one that targeted component 0 (broadcast) of that system."""
        system, command = msg.get_srcSystem(), int(msg.command)
        for component in (msg.get_srcComponent(), 0):
            for fut in self._waiting.get((system, component, command), []):
                if not fut.done():
                    fut.set_result(msg)
                    return
