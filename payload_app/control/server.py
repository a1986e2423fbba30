"""Mission control server: routes commands and parameters from the link to their handlers.

One :class:`ControlServer` serves the supervisor component (191: MAV_CMD_USER_1, parameters,
SET_MESSAGE_INTERVAL) and the camera components (100-102: the camera protocol). Rules applied
to every received command, in order:

1. addressed to another system, or to a component that is not ours -> ignored (counted);
2. signing required and the message not signed -> COMMAND_ACK DENIED (counted), never executed;
   PARAM_SET is refused the same way (the current value is echoed);
3. a retransmission (``confirmation`` > 0, same sender, command and params within
   ``RETRY_WINDOW_S`` of the original) gets the original's ACK again and is not executed twice
   (a lost ACK must not fire the trigger twice). The cache of recent commands is time-ordered and
   holds at most ``RETRY_CACHE_SIZE`` entries: expired and surplus entries leave from the old end,
   so a flood of commands from spoofed senders costs O(1) per command, never a stall;
4. the handler's reply -> COMMAND_ACK (always first), then the messages it produced.

Commands to component 0 (broadcast) are handled once: camera commands by the first camera,
the rest by the supervisor. Any exception in a handler becomes an ACK with FAILED; nothing
escapes into the link.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType, TracebackType
from typing import Any

from payload_app.aio import cancel_and_wait
from payload_app.control.camera_protocol import CameraComponent
from payload_app.control.capture_state import CaptureState
from payload_app.control.commands import (
    BadParam,
    Cmd,
    CommandReply,
    CommandRequest,
    MavResult,
    denied,
    finite,
    whole,
)
from payload_app.control.detection_command import DetectionCommand
from payload_app.control.param_protocol import ParameterProtocol
from payload_app.control.parameters import ParameterError, ParameterTable
from payload_app.control.protocols import (
    CaptureController,
    DetectionSwitchProtocol,
    MessageRates,
    TrackSelection,
)
from payload_app.control.settings import ControlSettings
from payload_app.control.statustext import SEVERITY_INFO, StatusTextOutbox
from payload_app.mavlink.protocols import MessageLink

log = logging.getLogger(__name__)

RETRY_WINDOW_S = 3.0
RETRY_CACHE_SIZE = 1024
"""Most recent commands remembered for retransmission detection (oldest forgotten first)."""

CommandKey = tuple[int, int, int, int]
"""(source system, source component, our component, command)."""

CommandLog = Callable[[CommandRequest, int, CommandReply, str], None]
"""Told of every executed command: request, handling component, reply, source ("mission" or
"ground station", :meth:`ControlServer.command_source`)."""


@dataclass
class ControlCounters:
    """What the server saw: commands handled, refused for missing signature, misaddressed, failed."""

    commands: int = 0
    unsigned_refused: int = 0
    ignored_foreign: int = 0
    bad_params: int = 0
    unsupported: int = 0
    handler_failures: int = 0
    retransmissions: int = 0
    tick_failures: int = 0


class ControlServer:
    """Camera protocol, commands and parameters over ``link`` (an async context manager).

    ``capture`` is the trigger; ``detector`` the detector runtime; ``params`` the parameter table
    (persisted); ``rates`` whoever serves SET_MESSAGE_INTERVAL for the tracking messages and
    ``tracking`` whoever picks the primary track on CAMERA_TRACK_* (both: the report sink);
    ``images_captured`` the session's frame-set count (for CAMERA_CAPTURE_STATUS); ``storage_dir``
    the state directory (STORAGE_INFORMATION). ``require_signed``: refuse unsigned commands and
    parameter sets (set it when the link has a signing key).
    """

    def __init__(
        self, settings: ControlSettings, link: MessageLink, dialect: ModuleType, *,
        capture: CaptureController, detector: DetectionSwitchProtocol, params: ParameterTable, storage_dir: Path,
        rates: MessageRates | None = None, tracking: TrackSelection | None = None,
        images_captured: Callable[[], int] = lambda: 0, require_signed: bool = False,
        video_interval_s: float = 0.2, tick_hz: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        command_log: CommandLog | None = None,
    ) -> None:
        ours = {link.supervisor_component_id, *(c.component_id for c in settings.cameras)}
        link_components = getattr(link, "components", None)
        if link_components is not None and not ours <= set(link_components):
            raise ValueError(
                f"control components {sorted(ours)} are not all link components {sorted(link_components)}; "
                "make link.camera_component_ids match control.cameras"
            )
        self.settings = settings
        self._link = link
        self._d = dialect
        self._rates = rates
        self._command_log = command_log
        self._require_signed = require_signed
        self._tick_s = 1.0 / tick_hz
        self._t0_s = clock()
        self._clock = clock
        self.counters = ControlCounters()
        self.supervisor_id = link.supervisor_component_id
        self.outbox = StatusTextOutbox(
            link, dialect, component_id=self.supervisor_id, min_interval_s=settings.statustext_min_interval_s,
            max_queued=settings.statustext_queue_size, clock=clock,
        )
        self.params = params
        self.param_protocol = ParameterProtocol(params, dialect, self._send_from_supervisor)
        self.detection = DetectionCommand(detector, params, self.outbox, clock=clock)
        self.capture = CaptureState(capture, images_captured=images_captured, clock=clock)
        self.cameras: dict[int, CameraComponent] = {
            ident.component_id: CameraComponent(
                ident, dialect, settings, self.capture, boot_ms=self.boot_ms, storage_dir=storage_dir,
                video_interval_s=video_interval_s, on_video=self._on_video, tracking=tracking,
            )
            for ident in settings.cameras
        }
        self._primary_camera = settings.cameras[0].component_id
        self._unsubscribe: list[Callable[[], None]] = []
        self._task: asyncio.Task[None] | None = None
        self._recent: OrderedDict[CommandKey, tuple[CommandRequest, float, CommandReply]] = OrderedDict()
        """Recent commands, oldest first (insertion order = time order: the clock is monotonic)."""

    # ---- lifecycle --------------------------------------------------------------------------
    async def __aenter__(self) -> ControlServer:
        self.start()
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    def start(self) -> None:
        """Subscribe to the link and start the periodic tick (state machine, STATUSTEXT)."""
        if self._task is not None:
            return
        for name in ("COMMAND_LONG", "COMMAND_INT"):
            self._unsubscribe.append(self._link.subscribe(name, self._on_command))
        subs: list[tuple[str, Callable[[Any], None]]] = [
            ("PARAM_REQUEST_LIST", self._guard_param(self.param_protocol.on_request_list)),
            ("PARAM_REQUEST_READ", self._guard_param(self.param_protocol.on_request_read)),
            ("PARAM_SET", self._on_param_set),
        ]
        for name, cb in subs:
            self._unsubscribe.append(self._link.subscribe(name, cb, component=self.supervisor_id))
        self._task = asyncio.get_running_loop().create_task(self._tick_loop(), name="control-tick")

    async def close(self, drain_s: float = 2.0) -> None:
        """Unsubscribe, send what STATUSTEXT is still queued (at most ``drain_s``), stop the tick."""
        for unsubscribe in self._unsubscribe:
            unsubscribe()
        self._unsubscribe.clear()
        deadline = self._clock() + drain_s
        while self._task is not None and self.outbox.pending and self._clock() < deadline:
            await asyncio.sleep(0.05)
        await cancel_and_wait(self._task)
        self._task = None

    def announce(self, text: str, severity: int = SEVERITY_INFO) -> None:
        """Queue a STATUSTEXT from the supervisor (rate-limited to <= 1 Hz, none lost)."""
        self.outbox.post(text, severity)

    def boot_ms(self) -> int:
        """Milliseconds since this server started (``time_boot_ms`` of the camera messages)."""
        return int((self._clock() - self._t0_s) * 1000) & 0xFFFFFFFF

    async def _tick_loop(self) -> None:
        while True:
            self.tick()
            await asyncio.sleep(self._tick_s)

    def tick(self) -> None:
        """Advance the detection state machine, send owed final ACKs and the next STATUSTEXT.

        Each part is guarded on its own (one failing never starves the other, and never ends the
        tick task): the first failure is logged with its traceback, then one in 600 (once a
        minute at 10 Hz); all are counted in ``counters.tick_failures``.
        """
        try:
            for final in self.detection.tick():
                self._ack(final.request, CommandReply(final.result), self.supervisor_id)
        except Exception:
            self._tick_failed("detection state update failed")
        try:
            self.outbox.pump()
        except Exception:
            self._tick_failed("STATUSTEXT outbox failed")

    def _tick_failed(self, what: str) -> None:
        self.counters.tick_failures += 1
        if self.counters.tick_failures % 600 == 1:
            log.exception("%s (failure %d of the control tick)", what, self.counters.tick_failures)

    # ---- receive ----------------------------------------------------------------------------
    def _addressed_component(self, req: CommandRequest) -> int | None:
        """Which of our components handles ``req`` (None: not for us)."""
        if req.target_system not in (0, self._link.system_id):
            return None
        target = req.target_component
        if target == self.supervisor_id or target in self.cameras:
            return target
        if target == 0:
            return self._primary_camera if req.command in CameraComponent.HANDLED else self.supervisor_id
        return None

    def _on_command(self, msg: Any) -> None:
        try:
            req = CommandRequest.from_message(msg)
        except (AttributeError, TypeError, ValueError) as exc:
            log.warning("undecodable command %r: %s", msg, exc)
            return
        component = self._addressed_component(req)
        if component is None:
            self.counters.ignored_foreign += 1
            return
        self.counters.commands += 1
        if self._require_signed and not req.signed:
            self.counters.unsigned_refused += 1
            log.warning("unsigned command %d from %d/%d refused", req.command, req.source_system,
                        req.source_component)
            self._ack(req, denied("signature required"), component)
            return
        key = (req.source_system, req.source_component, component, req.command)
        now = self._clock()
        previous = self._recent.get(key)
        if (req.confirmation > 0 and previous is not None and previous[0].params == req.params
                and now - previous[1] < RETRY_WINDOW_S):
            self.counters.retransmissions += 1
            reply = previous[2]
        else:
            reply = self._execute(req, component)
            self._remember(key, req, now, reply)
        self._ack(req, reply, component)
        for out in reply.messages:
            self._link.send(out, component_id=component)
        if self._command_log is not None:
            try:
                self._command_log(req, component, reply, self.command_source(req))
            except Exception:
                log.exception("command log failed")

    def command_source(self, req: CommandRequest) -> str:
        """"mission" when our autopilot sent it (a mission item it reached), else "ground station"."""
        autopilot = getattr(self._link, "autopilot_component", 1)
        from_autopilot = (req.source_system, req.source_component) == (self._link.system_id, autopilot)
        return "mission" if from_autopilot else "ground station"

    def _remember(self, key: CommandKey, req: CommandRequest, now: float, reply: CommandReply) -> None:
        """Cache ``reply`` for retransmissions of ``req``; drop expired and surplus entries (oldest first)."""
        recent = self._recent
        recent[key] = (req, now, reply)
        recent.move_to_end(key)
        while recent:
            oldest = next(iter(recent.values()))
            if len(recent) <= RETRY_CACHE_SIZE and now - oldest[1] < RETRY_WINDOW_S:
                break
            recent.popitem(last=False)

    def _execute(self, req: CommandRequest, component: int) -> CommandReply:
        try:
            if req.command == Cmd.SET_MESSAGE_INTERVAL:  # any of our components: the streams are shared
                reply = self._set_message_interval(req)
            elif component in self.cameras:
                reply = self.cameras[component].handle(req)
            else:
                reply = self._supervisor_command(req)
        except BadParam as exc:
            reply = denied(str(exc))
        except Exception as exc:
            log.exception("command %d on component %d failed", req.command, component)
            self.counters.handler_failures += 1
            reply = CommandReply(MavResult.FAILED, reason=f"{type(exc).__name__}: {exc}")
        if reply.result == MavResult.DENIED:
            self.counters.bad_params += 1
        elif reply.result == MavResult.UNSUPPORTED:
            self.counters.unsupported += 1
        if reply.reason:
            log.info("command %d -> %s: %s", req.command, reply.result.name, reply.reason)
        return reply

    def _supervisor_command(self, req: CommandRequest) -> CommandReply:
        if req.command == Cmd.USER_1:
            return self.detection.handle_user_1(req)
        return CommandReply(MavResult.UNSUPPORTED, reason=f"command {req.command} not supported by the supervisor")

    def _set_message_interval(self, req: CommandRequest) -> CommandReply:
        message_id = whole(req, 1, "message id", 0, 2**24)
        interval_us = finite(req, 2, "interval us")
        if interval_us < -1 or (0 < interval_us < 1e6 / self.settings.max_message_interval_hz):
            return denied(f"interval {interval_us:g} us: allowed -1 (off), 0 (default) or >= "
                          f"{1e6 / self.settings.max_message_interval_hz:g}")
        if self._rates is None or not self._rates.set_message_interval(message_id, interval_us):
            return CommandReply(MavResult.UNSUPPORTED, reason=f"message {message_id} is not ours to stream")
        return CommandReply(MavResult.ACCEPTED)

    def _on_video(self, started: bool) -> None:
        """Continuous capture ("video") means continuous detection: switch detection with it."""
        if bool(self.params.get("DET_ENABLE")) != started:
            try:
                self.params.set("DET_ENABLE", float(started))
            except ParameterError as exc:
                log.error("cannot switch detection with video capture: %s", exc)

    # ---- parameters -------------------------------------------------------------------------
    def _guard_param(self, handler: Callable[[Any], None]) -> Callable[[Any], None]:
        def guarded(msg: Any) -> None:
            if msg.target_system not in (0, self._link.system_id):
                self.counters.ignored_foreign += 1
                return
            try:
                handler(msg)
            except Exception:
                log.exception("parameter request %s failed", msg.get_type())

        return guarded

    def _on_param_set(self, msg: Any) -> None:
        if msg.target_system not in (0, self._link.system_id) or msg.target_component not in (0, self.supervisor_id):
            self.counters.ignored_foreign += 1
            return
        allowed = not self._require_signed or bool(msg.get_signed())
        if not allowed:
            self.counters.unsigned_refused += 1
        try:
            self.param_protocol.on_set(msg, allowed=allowed)
        except Exception:
            log.exception("PARAM_SET failed")

    # ---- send -------------------------------------------------------------------------------
    def _send_from_supervisor(self, msg: Any) -> None:
        self._link.send(msg, component_id=self.supervisor_id)

    def _ack(self, req: CommandRequest, reply: CommandReply, component: int) -> None:
        ack = self._d.MAVLink_command_ack_message(
            command=req.command & 0xFFFF, result=int(reply.result), progress=max(0, min(255, reply.progress)),
            result_param2=0, target_system=req.source_system, target_component=req.source_component,
        )
        self._link.send(ack, component_id=component)
