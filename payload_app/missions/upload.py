"""The ground side of the mission protocol: upload, download, start, and follow a mission.

:class:`MissionClient` sends through ``send(msg)`` (e.g. :meth:`payload_app.report.gcs.GroundTool.send`)
and must be fed every received message (:meth:`MissionClient.on_message`). Upload answers each
MISSION_REQUEST_INT (and legacy MISSION_REQUEST) with the requested item, sends MISSION_COUNT
again while the autopilot has not asked for anything, and ends on the autopilot's MISSION_ACK.
:meth:`MissionClient.start` does what a pilot does in QGroundControl: arm, then
MAV_CMD_MISSION_START. :attr:`MissionClient.progress` follows MISSION_CURRENT and
MISSION_ITEM_REACHED.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

from payload_app.missions.items import MissionItem, MissionResult

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_MISSION_START = 300
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
MAV_AUTOPILOT_PX4 = 12
MISSION_STATES = {0: "unknown", 1: "no mission", 2: "not started", 3: "active", 4: "paused", 5: "complete"}


class MissionTransferError(RuntimeError):
    """An upload or download failed; ``result`` is the autopilot's MISSION_ACK type (None: timeout)."""

    def __init__(self, message: str, result: MissionResult | int | None = None) -> None:
        super().__init__(message)
        self.result = result


@dataclass
class MissionProgress:
    """What the autopilot says about the mission it flies."""

    current_seq: int | None = None
    total: int = 0
    state: str = "unknown"
    reached: list[tuple[float, int]] = field(default_factory=list)
    """(local monotonic s, seq) of every MISSION_ITEM_REACHED."""

    def line(self) -> str:
        if self.current_seq is None:
            return "mission: no MISSION_CURRENT yet"
        last = f", last reached {self.reached[-1][1]}" if self.reached else ""
        return f"mission: item {self.current_seq} of {self.total} ({self.state}){last}"


class MissionClient:
    """Mission protocol client towards ``target_system``/``target_component`` (the autopilot)."""

    def __init__(self, send: Callable[[Any], bool], dialect: ModuleType, *, target_system: int = 1,
                 target_component: int = 1, retry_s: float = 0.5, timeout_s: float = 10.0) -> None:
        self._send = send
        self._d = dialect
        self.target = (target_system, target_component)
        self.retry_s, self.timeout_s = retry_s, timeout_s
        self.progress = MissionProgress()
        self.autopilot: int | None = None
        self._queue: asyncio.Queue[Any] | None = None

    # ---- receive ----------------------------------------------------------------------------
    def on_message(self, msg: Any) -> None:
        """Feed every received message (the client keeps what concerns it)."""
        kind = msg.get_type()
        if (msg.get_srcSystem(), msg.get_srcComponent()) != self.target:
            return
        if kind == "HEARTBEAT":
            self.autopilot = int(msg.autopilot)
        elif kind == "MISSION_CURRENT":
            self.progress.current_seq, self.progress.total = int(msg.seq), int(msg.total)
            self.progress.state = MISSION_STATES.get(int(getattr(msg, "mission_state", 0)), "unknown")
        elif kind == "MISSION_ITEM_REACHED":
            self.progress.reached.append((time.monotonic(), int(msg.seq)))
        if self._queue is not None and kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK",
                                                "MISSION_COUNT", "MISSION_ITEM_INT", "COMMAND_ACK"):
            self._queue.put_nowait(msg)

    async def _next(self, deadline: float, wait_s: float) -> Any | None:
        assert self._queue is not None
        timeout = min(wait_s, deadline - time.monotonic())
        if timeout <= 0:
            return None
        try:
            return await asyncio.wait_for(self._queue.get(), timeout)
        except asyncio.TimeoutError:
            return None

    # ---- upload / download ------------------------------------------------------------------
    async def upload(self, items: Sequence[MissionItem]) -> float:
        """Upload ``items`` (seq 0..N-1); returns seconds taken. Raises :class:`MissionTransferError`."""
        d, (sys_id, comp_id) = self._d, self.target
        items = [it.renumbered(i) for i, it in enumerate(items)]
        self._queue = asyncio.Queue()
        t0 = time.monotonic()
        deadline = t0 + self.timeout_s
        try:
            self._send(d.MAVLink_mission_count_message(sys_id, comp_id, len(items), 0))
            asked = False
            while True:
                msg = await self._next(deadline, self.retry_s)
                if msg is None:
                    if time.monotonic() >= deadline:
                        raise MissionTransferError(f"no answer from the autopilot within {self.timeout_s:g} s")
                    if not asked:
                        self._send(d.MAVLink_mission_count_message(sys_id, comp_id, len(items), 0))
                    continue
                kind = msg.get_type()
                if kind == "MISSION_ACK" and getattr(msg, "mission_type", 0) == 0:
                    if msg.type == MissionResult.ACCEPTED:
                        return time.monotonic() - t0
                    name = MissionResult(msg.type).name if msg.type in iter(MissionResult) else str(msg.type)
                    raise MissionTransferError(f"autopilot refused the mission: MAV_MISSION_{name}", msg.type)
                if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and 0 <= msg.seq < len(items):
                    asked = True
                    deadline = time.monotonic() + self.timeout_s
                    it = items[msg.seq]
                    if kind == "MISSION_REQUEST":
                        self._send(d.MAVLink_mission_item_message(sys_id, comp_id, *it.float_fields()))
                    else:
                        self._send(d.MAVLink_mission_item_int_message(sys_id, comp_id, *it.int_fields()))
        finally:
            self._queue = None

    async def download(self) -> list[MissionItem]:
        """The autopilot's mission (MISSION_REQUEST_LIST, then each item with MISSION_REQUEST_INT)."""
        d, (sys_id, comp_id) = self._d, self.target
        self._queue = asyncio.Queue()
        deadline = time.monotonic() + self.timeout_s
        try:
            self._send(d.MAVLink_mission_request_list_message(sys_id, comp_id, 0))
            count: int | None = None
            got: dict[int, MissionItem] = {}
            while count is None or len(got) < count:
                msg = await self._next(deadline, self.retry_s)
                if msg is None:
                    if time.monotonic() >= deadline:
                        raise MissionTransferError("download timed out")
                    if count is None:
                        self._send(d.MAVLink_mission_request_list_message(sys_id, comp_id, 0))
                    else:
                        self._request(len(got))
                    continue
                if msg.get_type() == "MISSION_COUNT" and count is None:
                    count = int(msg.count)
                    if count:
                        self._request(0)
                elif msg.get_type() == "MISSION_ITEM_INT" and count is not None and msg.seq == len(got):
                    got[msg.seq] = MissionItem.from_message(msg)
                    deadline = time.monotonic() + self.timeout_s
                    if len(got) < count:
                        self._request(len(got))
            self._send(d.MAVLink_mission_ack_message(sys_id, comp_id, 0, 0))
            return [got[i] for i in range(count)]
        finally:
            self._queue = None

    def _request(self, seq: int) -> None:
        self._send(self._d.MAVLink_mission_request_int_message(*self.target, seq, 0))

    # ---- commands ---------------------------------------------------------------------------
    async def command(self, command: int, *params: float) -> int:
        """COMMAND_LONG to the autopilot (retried with ``confirmation``); returns MAV_RESULT."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self._queue = asyncio.Queue()
        try:
            for confirmation in range(5):
                self._send(self._d.MAVLink_command_long_message(*self.target, command, confirmation, *p))
                deadline = time.monotonic() + self.retry_s * 2
                while (msg := await self._next(deadline, self.retry_s * 2)) is not None:
                    if msg.get_type() == "COMMAND_ACK" and msg.command == command:
                        return int(msg.result)
            raise MissionTransferError(f"no COMMAND_ACK for command {command}")
        finally:
            self._queue = None

    async def start(self) -> None:
        """Arm, then MAV_CMD_MISSION_START (QGroundControl's "start mission"); raises on refusal."""
        for command, params, what in ((MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arm"),
                                      (MAV_CMD_MISSION_START, (0.0, 0.0), "start the mission")):
            result = await self.command(command, *params)
            if result not in (MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS):
                raise MissionTransferError(f"autopilot refused to {what} (MAV_RESULT {result})", result)


async def fly_plan(client: MissionClient, plan: Any, *, heartbeat_timeout_s: float = 30.0,
                   say: Callable[[str], None] = print) -> float:
    """What a pilot does with a plan: wait for the autopilot, upload ``plan``
    (:class:`~payload_app.missions.plan_file.Plan`, home item added for ArduPilot), arm, start.
    Returns the upload's seconds; raises :class:`MissionTransferError`."""
    deadline = time.monotonic() + heartbeat_timeout_s
    while client.autopilot is None:
        if time.monotonic() > deadline:
            raise MissionTransferError(f"no heartbeat from autopilot {client.target} within {heartbeat_timeout_s:g} s")
        await asyncio.sleep(0.1)
    items = plan.for_autopilot(client.autopilot)
    upload_s = await client.upload(items)
    say(f"ground tool: mission of {len(items)} items uploaded in {upload_s:.2f} s")
    await client.start()
    say("ground tool: armed and started the mission (MAV_CMD_MISSION_START)")
    return upload_s


def attach(tool: Any, dialect: ModuleType) -> MissionClient:
    """A client on a ground tool (``send``, ``listeners``, ``status_lines`` as
    :class:`~payload_app.report.gcs.GroundTool` has them): fed its messages, progress in its table."""
    client = MissionClient(tool.send, dialect)
    tool.listeners.append(client.on_message)
    tool.status_lines.append(client.progress.line)
    return client
