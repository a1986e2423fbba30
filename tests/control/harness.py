"""A payload control rig over real UDP: the real MavlinkLink, ControlServer and a GCS client.

The client is a bare pymavlink MAVLink encoder/parser of the private dialect on an asyncio UDP
socket (system 255, component 190), so what it sees is what a ground station sees on the wire.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import asynccontextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from payload_app.control.parameters import ParameterTable, payload_parameters
from payload_app.control.server import CommandLog, ControlServer
from payload_app.control.settings import ControlSettings
from payload_app.mavlink.dialect import load_dialect
from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings
from payload_app.mavlink.signing import enable_signing
from payload_app.report.settings import ReportSettings
from payload_app.report.sink import ReportSink
from tests.control.timed_capture import TimedCapture
from tests.ports import free_udp_port
from tests.report.factories import make_frame_set

D = load_dialect("payload_app")
PAYLOAD_SYSID = 1


class WarmingDetector:
    """Stands in for the detector runtime (another stage): warm ``warmup_s`` after being enabled."""

    def __init__(self, warmup_s: float = 0.0, profiles: Sequence[str] = ("day", "night")) -> None:
        self.warmup_s = warmup_s
        self.enabled = False
        self._enabled_at: float | None = None
        self.missing: list[str] = []
        self._profiles = list(profiles)
        self.profile = 0

    def set_detection_enabled(self, enabled: bool) -> None:
        self.enabled = enabled
        self._enabled_at = time.monotonic() if enabled else None

    def detector_ready(self) -> bool:
        return self._enabled_at is not None and time.monotonic() - self._enabled_at >= self.warmup_s

    def missing_inputs(self) -> list[str]:
        return list(self.missing)

    def profiles(self) -> list[str]:
        return list(self._profiles)

    def select_profile(self, index: int) -> None:
        if not 0 <= index < len(self._profiles):
            raise ValueError(f"profile {index} out of range")
        self.profile = index


def camera_payload(link: MavlinkLink, storage_dir: Path) -> tuple[ControlServer, ReportSink, TimedCapture]:
    """The payload's camera side on ``link``: control server (warm detector), report sink and a capture.

    Enter the server and the sink; ``capture.shots`` counts the frame sets the camera protocol took.
    """
    sink = ReportSink(ReportSettings(), link, D)
    capture = TimedCapture(lambda index, t_ns: sink.on_frame_set(make_frame_set(index)))
    params = ParameterTable(payload_parameters(ControlSettings(), ReportSettings()), None)
    server = ControlServer(ControlSettings(), link, D, capture=capture, detector=WarmingDetector(),
                           params=params, storage_dir=storage_dir, images_captured=lambda: sink.images_captured)
    return server, sink, capture


@asynccontextmanager
async def loop_lag_probe(period_s: float = 0.005) -> AsyncIterator[list[float]]:
    """A ticker on the running loop: yields the list of its lags (s beyond ``period_s``), filled until exit."""
    lags: list[float] = []

    async def ticker() -> None:
        while True:
            t0 = time.perf_counter()
            await asyncio.sleep(period_s)
            lags.append(time.perf_counter() - t0 - period_s)

    task = asyncio.create_task(ticker())
    try:
        yield lags
    finally:
        task.cancel()
        with suppress(asyncio.CancelledError):
            await task


class _Proto(asyncio.DatagramProtocol):
    def __init__(self, client: GcsClient) -> None:
        self.client = client

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.client._datagram(data)


class GcsClient:
    """A ground station on UDP talking to ``127.0.0.1:port``; records every decoded message."""

    def __init__(self, port: int, *, key: bytes | None = None) -> None:
        self.port = port
        self.mav = D.MAVLink(None, 255, 190)
        self.parser = D.MAVLink(None)
        self.parser.robust_parsing = True
        if key is not None:
            enable_signing(self.mav, key)
            enable_signing(self.parser, key, sign_outgoing=False)
        self.received: list[Any] = []
        self.rx_times: list[float] = []
        """``time.monotonic()`` of each received message (same index as ``received``)."""
        self._event = asyncio.Event()
        self.transport: asyncio.DatagramTransport | None = None

    async def start(self) -> GcsClient:
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(
            lambda: _Proto(self), remote_addr=("127.0.0.1", self.port))
        # A test that pauses reading (tests/mavlink/test_link_fuzz.py) must not lose what arrives
        # meanwhile: on a loaded machine the pause outlasted the default ~200 KB buffer (4 of 102
        # messages lost once). 4 MB, as far as the kernel allows (net.core.rmem_max).
        sock = self.transport.get_extra_info("socket")
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.send(D.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        return self

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()

    def _datagram(self, data: bytes) -> None:
        for msg in self.parser.parse_buffer(data) or ():
            if msg.get_type() != "BAD_DATA":
                self.received.append(msg)
                self.rx_times.append(time.monotonic())
        self._event.set()

    def send(self, msg: Any) -> None:
        assert self.transport is not None
        self.transport.sendto(bytes(msg.pack(self.mav)))
        self.mav.seq = (self.mav.seq + 1) % 256

    def of_type(self, msg_type: str, start: int = 0) -> list[Any]:
        return [m for m in self.received[start:] if m.get_type() == msg_type]

    async def expect(self, msg_type: str, match: Callable[[Any], bool] = lambda m: True, *, start: int = 0,
                     timeout_s: float = 3.0) -> Any:
        """The first ``msg_type`` message at index >= ``start`` for which ``match`` holds."""
        deadline = time.monotonic() + timeout_s
        while True:
            for m in self.received[start:]:
                if m.get_type() == msg_type and match(m):
                    return m
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                got = [m.get_type() for m in self.received[start:]]
                raise TimeoutError(f"no {msg_type} within {timeout_s} s; got {got}")
            self._event.clear()
            with suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._event.wait(), remaining)

    async def command(self, component: int, command: int, *params: float, system: int = PAYLOAD_SYSID,
                      timeout_s: float = 3.0) -> tuple[Any, int]:
        """Send COMMAND_LONG; return (first COMMAND_ACK for it, index where the reply began)."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        start = len(self.received)
        self.send(D.MAVLink_command_long_message(system, component, command, 0, *p))
        ack = await self.expect("COMMAND_ACK", lambda m: m.command == command, start=start, timeout_s=timeout_s)
        return ack, start


@dataclass
class Rig:
    link: MavlinkLink
    server: ControlServer
    client: GcsClient
    detector: WarmingDetector
    capture: TimedCapture
    params: ParameterTable
    shots: list[int] = field(default_factory=list)
    sink: ReportSink | None = None


@asynccontextmanager
async def control_rig(
    state_dir: Path, *, key_file: Path | None = None, client_key: bytes | None = None,
    detector: WarmingDetector | None = None, control: ControlSettings | None = None, with_sink: bool = False,
    supervisor_component_id: int = 191, link_overrides: dict[str, Any] | None = None,
    command_log: CommandLog | None = None,
) -> AsyncIterator[Rig]:
    port = free_udp_port()
    link = MavlinkLink(LinkSettings(url=f"udpin:127.0.0.1:{port}", message_rates_hz={}, signing_key_file=key_file,
                                    supervisor_component_id=supervisor_component_id, **(link_overrides or {})),
                       dialect=D)
    control = control or ControlSettings()
    detector = detector or WarmingDetector()
    shots: list[int] = []
    capture = TimedCapture(lambda index, t_ns: shots.append(index))
    params = ParameterTable(payload_parameters(control, ReportSettings()), state_dir / control.parameters_file)
    async with link:
        sink = ReportSink(ReportSettings(), link, D) if with_sink else None
        server = ControlServer(control, link, D, capture=capture, detector=detector, params=params,
                               storage_dir=state_dir, require_signed=key_file is not None,
                               images_captured=lambda: len(shots), rates=sink, tracking=sink,
                               command_log=command_log)
        async with server, (sink if sink is not None else contextlib.nullcontext()):
            client = await GcsClient(port, key=client_key).start()
            await asyncio.sleep(0.05)
            try:
                yield Rig(link, server, client, detector, capture, params, shots, sink)
            finally:
                client.close()
                await capture.aclose()
                params.close()
