"""The MAVLink link: one transport, MAVLink 2 always, several component identities.

:class:`MavlinkLink` is an async context manager. While open it

* receives bytes (UDP datagram endpoint, TCP stream or a serial reader thread), parses them
  with the dialect's parser in robust mode and dispatches decoded messages to subscribers;
  bad data of any kind is counted, never raised;
* learns the autopilot's system id from its HEARTBEAT (``autopilot != MAV_AUTOPILOT_INVALID``
  from ``autopilot_component_id``) and from then on sends with that system id;
* heartbeats at ``heartbeat_hz`` as the supervisor (ONBOARD_CONTROLLER) and as each camera
  component (CAMERA), each with its own encoder and sequence numbers;
* sends queued messages from a bounded tx queue (thread-safe :meth:`MavlinkLink.send`);
* watches the autopilot: lost after ``autopilot_timeout_s`` without heartbeat, recovered when
  it returns, rebooted when its ``time_boot_ms`` steps back; asks for the configured message
  rates when the autopilot is found, recovers or reboots;
* optionally signs (and requires signatures: then only verified packets reach subscribers, the
  tlog or the ``udpin`` reply address; signing timestamps follow the clock, see
  :mod:`.signing_clock`) and records a size-capped tlog.

Time base: local times are ``time.monotonic_ns()``; signing timestamps come from ``unix_time_s``
(``time.time`` unless a test drives it).
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType, TracebackType
from typing import Any

from payload_app.mavlink.autopilot_watch import MAV_AUTOPILOT_INVALID, AutopilotWatch
from payload_app.mavlink.commands import (
    MAV_RESULT_IN_PROGRESS,
    CommandAck,
    CommandTimeout,
    PendingCommands,
)
from payload_app.mavlink.dialect import load_dialect
from payload_app.mavlink.dispatch import Callback, Dispatcher
from payload_app.mavlink.health import AutopilotEvent, AutopilotState, LinkHealth
from payload_app.mavlink.parser import PacketParser
from payload_app.mavlink.peer_filter import PeerFilter
from payload_app.mavlink.settings import LinkSettings
from payload_app.mavlink.signing import enable_signing, read_key_file
from payload_app.mavlink.signing_clock import PERSIST_INTERVAL_S, SigningClock
from payload_app.mavlink.tlog import TlogWriter
from payload_app.mavlink.transport import Transport, make_transport
from payload_app.mavlink.txqueue import TxQueue
from payload_app.mavlink.urls import parse_url

_log = logging.getLogger(__name__)

MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_TYPE_CAMERA = 30
MAV_STATE_ACTIVE = 4
MAV_CMD_SET_MESSAGE_INTERVAL = 511

AutopilotCallback = Callable[[AutopilotEvent], None]


class MavlinkLink:
    """MAVLink 2 connection of the payload (see the module docstring).

    ``dialect``: a pymavlink dialect module (default: :func:`load_dialect` of
    ``settings.dialect``). ``transport``: replaces the one built from ``settings.url`` (tests).
    ``signing_timestamp_file``: where the latest signing timestamp is persisted across restarts
    (the service passes one in its state directory; None: not persisted). ``unix_time_s``: the
    wall clock signing timestamps follow. Raises ``ValueError`` for a bad URL, an unknown message
    name in ``message_rates_hz`` or a bad signing key file.
    """

    def __init__(
        self,
        settings: LinkSettings,
        *,
        dialect: ModuleType | None = None,
        transport: Transport | None = None,
        signing_timestamp_file: Path | None = None,
        unix_time_s: Callable[[], float] = time.time,
    ) -> None:
        self.settings = settings
        self.url = parse_url(settings.url, default_baud=settings.baud)
        self.dialect = dialect if dialect is not None else load_dialect(settings.dialect)
        for name in settings.message_rates_hz:
            self.message_id(name)  # unknown names fail here, not later on the autopilot
        if settings.supervisor_component_id in settings.camera_component_ids:
            raise ValueError(
                f"supervisor_component_id {settings.supervisor_component_id} is also a camera component id"
            )
        self.components: tuple[int, ...] = (settings.supervisor_component_id, *settings.camera_component_ids)
        self._signing_key = read_key_file(settings.signing_key_file) if settings.signing_key_file else None
        self._transport: Transport = (
            transport
            if transport is not None
            else make_transport(
                self.url,
                allowed_peers=PeerFilter(settings.allowed_peers),
                tx_buffer_max_bytes=settings.tx_buffer_max_bytes,
                rx_buffer_bytes=settings.rx_buffer_bytes,
            )
        )

        self._system_id = settings.default_system_id
        self._encoders = {cid: self.dialect.MAVLink(None, self._system_id, cid) for cid in self.components}
        rx_mav = self.dialect.MAVLink(None)
        self._signing_clock: SigningClock | None = None
        if self._signing_key is not None:
            for enc in self._encoders.values():
                enable_signing(enc, self._signing_key, link_id=settings.signing_link_id)
            enable_signing(rx_mav, self._signing_key, sign_outgoing=False)
            self._signing_clock = SigningClock(
                rx_mav, self._encoders.values(), timestamp_file=signing_timestamp_file, unix_time_s=unix_time_s
            )
        self._parser = PacketParser(self.dialect, rx_mav)
        self._dispatcher = Dispatcher(self.components, self._system_id)
        self._pending = PendingCommands()
        self._watch = AutopilotWatch(
            component_id=settings.autopilot_component_id,
            system_id=settings.autopilot_system_id,
            timeout_s=settings.autopilot_timeout_s,
            backstep_ms=settings.reboot_backstep_ms,
        )
        self._state_callbacks: list[AutopilotCallback] = []

        self._tx: TxQueue[tuple[Any, int]] = TxQueue(settings.tx_queue_size, settings.tx_overflow)
        self._tx_wakeup: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._rate_task: asyncio.Task[None] | None = None
        self._tlog: TlogWriter | None = None
        self._open = False

        counters = ("rx_bytes", "tx_packets", "tx_bytes", "tx_failed", "other_system_rx", "own_echo")
        self._counts = dict.fromkeys(counters, 0)
        self._dispatcher.subscribe("HEARTBEAT", self._on_heartbeat, promiscuous=True)
        self._dispatcher.subscribe("COMMAND_ACK", self._pending.on_ack)

    # ----------------------------------------------------------------- lifecycle
    async def __aenter__(self) -> MavlinkLink:
        await self.start()
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    async def start(self) -> None:
        """Open the transport and start the heartbeat, tx and watchdog tasks."""
        if self._open:
            return
        self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()
        self._tx_wakeup = asyncio.Event()
        s = self.settings
        if s.tlog_file is not None:
            self._tlog = TlogWriter(s.tlog_file, max_bytes=s.tlog_max_bytes, keep_files=s.tlog_keep_files)
        await self._transport.open(self._on_bytes)
        self._open = True
        self._send_heartbeats()  # udpout: the first datagram lets a hub learn our address
        self._tasks = [
            asyncio.create_task(self._tx_loop(), name="mavlink-tx"),
            asyncio.create_task(self._heartbeat_loop(), name="mavlink-heartbeat"),
            asyncio.create_task(self._watchdog_loop(), name="mavlink-watchdog"),
        ]
        if self._signing_clock is not None and self._signing_clock.timestamp_file is not None:
            self._tasks.append(asyncio.create_task(self._persist_loop(), name="mavlink-signing-timestamp"))
        _log.info("MAVLink link open on %s as system %d, components %s", self.url, self._system_id, self.components)
        if self.url.kind == "udpin" and self._signing_key is None and not self.settings.allowed_peers:
            _log.warning(
                "MAVLink %s listens without signing or allowed_peers: any host that reaches it can command "
                "the payload and become the address it answers",
                self.url,
            )

    async def close(self) -> None:
        """Stop the tasks, flush what is queued, close the transport and the tlog."""
        if not self._open:
            return
        self._open = False
        tasks = [*self._tasks, *([self._rate_task] if self._rate_task else [])]
        for task in tasks:
            task.cancel()
        for task in tasks:
            try:
                await task
            except asyncio.CancelledError:
                pass
            except Exception:  # it had already died: never hide why
                _log.exception("link task %r had failed", task.get_name())
        self._tasks, self._rate_task = [], None
        self._drain_tx()
        await self._transport.close()
        if self._signing_clock is not None:
            await asyncio.to_thread(self._signing_clock.persist)
        if self._tlog is not None:
            self._tlog.close()  # kept: its counters stay readable; writes after close are no-ops

    # ----------------------------------------------------------------- identity
    @property
    def system_id(self) -> int:
        """System id we send with: the autopilot's once known, else ``default_system_id``."""
        return self._system_id

    @property
    def supervisor_component_id(self) -> int:
        """Our main component id (``[link] supervisor_component_id``, the one owner of it)."""
        return self.settings.supervisor_component_id

    @property
    def autopilot_sysid(self) -> int | None:
        return self._watch.sysid

    @property
    def autopilot_component(self) -> int:
        return self.settings.autopilot_component_id

    @property
    def connected(self) -> bool:
        """True while autopilot heartbeats arrive within ``autopilot_timeout_s``."""
        return self._watch.connected

    @property
    def transport(self) -> Transport:
        return self._transport

    @property
    def signing_timestamp_file(self) -> Path | None:
        """Where the latest signing timestamp is persisted (None: signing off or not persisted)."""
        return self._signing_clock.timestamp_file if self._signing_clock is not None else None

    def message_id(self, msg_name: str) -> int:
        """MAVLink id of ``msg_name`` in this dialect; ``ValueError`` when the dialect lacks it."""
        msg_id = getattr(self.dialect, f"MAVLINK_MSG_ID_{str(msg_name).upper()}", None)
        if not isinstance(msg_id, int):
            raise ValueError(f"unknown MAVLink message {msg_name!r} in dialect {self.dialect.__name__}")
        return msg_id

    def is_from_autopilot(self, msg: Any) -> bool:
        """True when ``msg`` was sent by the autopilot this link follows."""
        return self._watch.is_from_autopilot(msg)

    async def wait_autopilot(self, timeout_s: float) -> bool:
        """Wait until an autopilot heartbeat was seen and the link is connected."""
        deadline = time.monotonic() + timeout_s
        while not self._watch.connected:
            if time.monotonic() >= deadline:
                return False
            await asyncio.sleep(0.02)
        return True

    # ----------------------------------------------------------------- subscribe
    def subscribe(
        self,
        msg_type: str,
        callback: Callback,
        *,
        component: int | None = None,
        from_autopilot: bool = False,
        promiscuous: bool = False,
    ) -> Callable[[], None]:
        """Call ``callback(msg)`` on the event loop for each received ``msg_type`` (``"*"``: all).

        Messages with target fields are delivered only when addressed to our system and to
        ``component`` (``None``: any of our components). ``from_autopilot``: only messages from
        the followed autopilot. ``promiscuous``: ignore addressing (a wildcard subscription).
        Returns the unsubscribe function.
        """
        if from_autopilot:
            inner = callback

            def callback(msg: Any) -> None:
                if self.is_from_autopilot(msg):
                    inner(msg)

        return self._dispatcher.subscribe(msg_type, callback, component=component, promiscuous=promiscuous)

    def on_autopilot_state(self, callback: AutopilotCallback) -> Callable[[], None]:
        """Call ``callback(event)`` when the autopilot is found, lost, recovered or rebooted."""
        self._state_callbacks.append(callback)

        def remove() -> None:
            if callback in self._state_callbacks:
                self._state_callbacks.remove(callback)

        return remove

    # ----------------------------------------------------------------- send
    def send(self, msg: Any, *, component_id: int | None = None) -> bool:
        """Queue ``msg`` (a dialect message object) for sending as ``component_id``.

        Thread-safe. Returns False when the message was not queued (link closed, unknown
        component, or the queue is full with ``tx_overflow="reject_new"``); with
        ``"drop_oldest"`` the oldest queued message is dropped instead. Drops are counted.
        """
        comp = self.settings.supervisor_component_id if component_id is None else component_id
        if comp not in self._encoders:
            raise ValueError(f"component_id {comp} is not one of ours {self.components}")
        if not self._open or not self._tx.put((msg, comp)):
            return False
        self._wake_tx()
        return True

    def _wake_tx(self) -> None:
        if self._tx_wakeup is None or self._loop is None:
            return
        if threading.get_ident() == self._loop_thread:
            self._tx_wakeup.set()
        elif not self._loop.is_closed():
            self._loop.call_soon_threadsafe(self._tx_wakeup.set)

    def _transmit(self, msg: Any, component_id: int) -> bool:
        enc = self._encoders[component_id]
        if self._signing_clock is not None:
            self._signing_clock.before_send(enc)
        try:
            buf = msg.pack(enc)
        except Exception as exc:  # a bad field value in a caller's message
            self._counts["tx_failed"] += 1
            _log.error("cannot encode %s from component %d: %s", msg.get_type(), component_id, exc)
            return False
        enc.seq = (enc.seq + 1) % 256
        dropped_before = self._transport.tx_dropped
        if not self._transport.write(buf):
            if self._transport.tx_dropped == dropped_before:  # a full send buffer counts as tx_dropped
                self._counts["tx_failed"] += 1
            return False
        self._counts["tx_packets"] += 1
        self._counts["tx_bytes"] += len(buf)
        if self._tlog is not None:
            self._tlog.write(buf)
        return True

    def _drain_tx(self) -> None:
        while (item := self._tx.pop()) is not None:
            self._transmit(*item)

    async def _tx_loop(self) -> None:
        assert self._tx_wakeup is not None
        while True:
            await self._tx_wakeup.wait()
            self._tx_wakeup.clear()
            self._drain_tx()

    # ----------------------------------------------------------------- heartbeats
    def _heartbeat_msg(self, component_id: int) -> Any:
        is_supervisor = component_id == self.settings.supervisor_component_id
        mav_type = MAV_TYPE_ONBOARD_CONTROLLER if is_supervisor else MAV_TYPE_CAMERA
        return self.dialect.MAVLink_heartbeat_message(mav_type, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3)

    def _send_heartbeats(self) -> None:
        for cid in self.components:
            self._transmit(self._heartbeat_msg(cid), cid)

    async def _heartbeat_loop(self) -> None:
        period = 1.0 / self.settings.heartbeat_hz
        while True:
            await asyncio.sleep(period)
            self._send_heartbeats()

    async def _persist_loop(self) -> None:
        assert self._signing_clock is not None
        while True:
            await asyncio.sleep(PERSIST_INTERVAL_S)
            await asyncio.to_thread(self._signing_clock.persist)

    # ----------------------------------------------------------------- receive
    def _on_bytes(self, data: bytes, is_datagram: bool) -> bool:
        """Transport callback (event loop thread): parse, then dispatch each message. True when
        ``data`` held a packet with a known id that parsed (and, with signing on, verified): only
        such a datagram may move a ``udpin`` reply address."""
        self._counts["rx_bytes"] += len(data)
        accepted = False
        for msg in self._parser.feed(data):
            accepted = self._handle(msg) or accepted
        if is_datagram:
            self._parser.end_datagram()
        return accepted

    def feed(self, data: bytes, *, is_datagram: bool = True) -> bool:
        """Inject received bytes as if they came from the transport (replay, benchmarks)."""
        return self._on_bytes(data, is_datagram)

    def _handle(self, msg: Any) -> bool:
        """Record and dispatch one parsed message; True when its id is known (CRC checked)."""
        if self._tlog is not None:
            self._tlog.write(msg.get_msgbuf())
        if msg.get_type().startswith("UNKNOWN_"):  # id not in the dialect: no header, no CRC (never with signing)
            self._dispatcher.dispatch(msg)
            return False
        src = msg.get_srcSystem()
        if src == self._system_id and msg.get_srcComponent() in self._encoders:
            self._counts["own_echo"] += 1
            return False
        autopilot = self._watch.sysid
        if autopilot is not None and src != autopilot:
            self._counts["other_system_rx"] += 1
        else:
            self._transition(self._watch.on_message(msg))
        self._dispatcher.dispatch(msg)
        return True

    def _on_heartbeat(self, msg: Any) -> None:
        self._transition(self._watch.on_heartbeat(msg, time.monotonic_ns()))

    def _transition(self, state: AutopilotState | None) -> None:
        """React to an autopilot state change: adopt its id, tell subscribers, ask for rates."""
        if state is None:
            return
        if state is AutopilotState.FOUND:
            self._adopt_system_id(self._watch.sysid or self._system_id)
        event = AutopilotEvent(state, self._watch.sysid or 0, time.monotonic_ns())
        for cb in list(self._state_callbacks):
            try:
                cb(event)
            except Exception:
                self._dispatcher.callback_errors += 1
                _log.exception("autopilot state callback %r failed", cb)
        if state is not AutopilotState.LOST:
            self._schedule_rate_requests()

    def _adopt_system_id(self, sysid: int) -> None:
        self._system_id = sysid
        self._dispatcher.own_system = sysid
        for enc in self._encoders.values():
            enc.srcSystem = sysid

    async def _watchdog_loop(self) -> None:
        period = min(0.1, self.settings.autopilot_timeout_s / 10)
        while True:
            await asyncio.sleep(period)
            self._transition(self._watch.check(time.monotonic_ns(), rx_backlog=lambda: self._transport.rx_backlog))
            if self._signing_clock is not None:
                self._signing_clock.refresh_receiver()

    # ----------------------------------------------------------------- commands
    async def command_long(
        self,
        target_component: int,
        command: int,
        *params: float,
        target_system: int | None = None,
        timeout_s: float | None = None,
        retries: int | None = None,
        component_id: int | None = None,
    ) -> CommandAck:
        """Send COMMAND_LONG and wait for its final COMMAND_ACK.

        Up to 7 ``params`` (missing ones are 0). ``target_system`` defaults to the autopilot's
        (or ``default_system_id``). Each of ``1 + retries`` attempts waits ``timeout_s`` (an
        IN_PROGRESS ack restarts the wait without resending); ``confirmation`` counts attempts.
        Raises :class:`CommandTimeout` when no final ack came.
        """
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        if not self._open:
            raise RuntimeError("command_long on a link that is not open")
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        ts = target_system if target_system is not None else (self._watch.sysid or self.settings.default_system_id)
        timeout = self.settings.command_timeout_s if timeout_s is None else timeout_s
        attempts = 1 + (self.settings.command_retries if retries is None else retries)
        comp = self.settings.supervisor_component_id if component_id is None else component_id
        for attempt in range(attempts):
            fut = self._pending.expect(ts, target_component, command)
            msg = self.dialect.MAVLink_command_long_message(ts, target_component, command, min(attempt, 255), *p)
            self._transmit(msg, comp)
            try:
                while True:
                    ack = await asyncio.wait_for(asyncio.shield(fut), timeout)
                    if ack.result != MAV_RESULT_IN_PROGRESS:
                        return CommandAck(
                            command=command,
                            result=int(ack.result),
                            progress=int(getattr(ack, "progress", 0) or 0),
                            result_param2=int(getattr(ack, "result_param2", 0) or 0),
                            attempts=attempt + 1,
                            from_system=ack.get_srcSystem(),
                            from_component=ack.get_srcComponent(),
                        )
                    self._pending.forget(ts, target_component, command, fut)
                    fut = self._pending.expect(ts, target_component, command)
            except asyncio.TimeoutError:
                continue
            finally:
                self._pending.forget(ts, target_component, command, fut)
        raise CommandTimeout(
            f"no COMMAND_ACK for command {command} from {ts}/{target_component} "
            f"after {attempts} attempts of {timeout:.2f} s"
        )

    async def request_message_interval(self, msg_name: str, rate_hz: float) -> CommandAck:
        """Ask the autopilot to stream ``msg_name`` at ``rate_hz`` (0 disables it)."""
        if not 0 <= rate_hz <= 1000:
            raise ValueError(f"rate_hz must be 0..1000 (0 disables), got {rate_hz}")
        interval_us = -1.0 if rate_hz == 0 else 1e6 / rate_hz
        return await self.command_long(
            self.settings.autopilot_component_id, MAV_CMD_SET_MESSAGE_INTERVAL, self.message_id(msg_name), interval_us
        )

    def _schedule_rate_requests(self) -> None:
        if not self.settings.message_rates_hz or not self._open:
            return
        if self._rate_task is not None and not self._rate_task.done():
            self._rate_task.cancel()
        self._rate_task = asyncio.get_running_loop().create_task(self._request_rates(), name="mavlink-rates")

    async def _request_rates(self) -> None:
        for name, rate in self.settings.message_rates_hz.items():
            try:
                ack = await self.request_message_interval(name, rate)
            except CommandTimeout as exc:
                _log.warning("message rate %s @ %.1f Hz: %s", name, rate, exc)
                continue
            level = logging.DEBUG if ack.accepted else logging.WARNING
            _log.log(level, "message rate %s @ %.1f Hz: %s", name, rate, ack.result_name)

    # ----------------------------------------------------------------- health
    def byte_counts(self) -> tuple[int, int]:
        """(tx bytes, rx bytes) since the link started: the link-rate counters alone, without the
        full :meth:`health` snapshot (which reads the kernel's socket table)."""
        return self._counts["tx_bytes"], self._counts["rx_bytes"]

    def health(self) -> LinkHealth:
        """A frozen snapshot of the link's state and counters."""
        c = self._parser.counters
        return LinkHealth(
            url=str(self.url),
            system_id=self._system_id,
            autopilot_sysid=self._watch.sysid,
            connected=self._watch.connected,
            since_heartbeat_s=self._watch.since_heartbeat_s(time.monotonic_ns()),
            rx_packets=c.packets,
            tx_packets=self._counts["tx_packets"],
            rx_bytes=self._counts["rx_bytes"],
            tx_bytes=self._counts["tx_bytes"],
            bad_crc=c.bad_crc,
            garbage_bytes=c.garbage_bytes,
            truncated=c.truncated,
            unknown_ids=c.unknown_ids,
            unknown_dropped=c.unknown_dropped,
            unsigned_dropped=c.unsigned_dropped,
            bad_signature=c.bad_signature,
            misaddressed=self._dispatcher.misaddressed,
            other_system_rx=self._counts["other_system_rx"],
            tx_dropped=self._tx.dropped + self._transport.tx_dropped,
            rx_rejected_peers=self._transport.rx_rejected,
            rx_overflows=self._transport.rx_overflows,
            tx_failed=self._counts["tx_failed"],
            callback_errors=self._dispatcher.callback_errors,
            autopilot_losses=self._watch.losses,
            autopilot_reboots=self._watch.reboots,
            signing=self._signing_key is not None,
            signing_suspended=self._signing_clock is not None and not self._signing_clock.signing,
            unsigned_sent=self._signing_clock.unsigned_sent if self._signing_clock is not None else 0,
            tlog_rotations=self._tlog.rotations if self._tlog is not None else 0,
        )
