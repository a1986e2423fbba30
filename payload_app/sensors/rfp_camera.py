"""Network cameras speaking RFP/1 (:mod:`payload_app.sensors.rfp`): frame cameras and the event camera.

:class:`RfpStream` is one connection: it reads the camera's HELLO, runs the clock exchange at
``clock_rate_hz`` in its own thread (:class:`~payload_app.sensors.camera_clock.CameraClockFit`),
and a receiver thread files FRAME messages by their echoed trigger tag and passes EVENTS bytes on.

:class:`RfpFrameCamera` (RGB or thermal, ``GRAY8`` or 16-bit ``Y16``) fires the trigger line for
each ``read(t)`` and returns that trigger's frame, stamped with the camera's exposure mid-time
mapped to local time: ``RawFrame.t_mono_ns`` is the exposure as the camera's clock saw it, not
the trigger. :class:`RfpEventCamera` fires the trigger too and feeds the EVT 3.0 stream to the
production :class:`~payload_app.sensors.event_camera.EventCamera` (decoding, windowing,
binning), whose sensor clock is mapped by the same exchange (24-bit EVT time wraps resolved).
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import BinaryIO

import numpy as np

from payload_app.sensors import rfp
from payload_app.sensors.camera import CameraError, FrameUnavailable, RawFrame
from payload_app.sensors.camera_clock import CameraClockFit
from payload_app.sensors.event_camera import EventCamera
from payload_app.sensors.settings import EventCameraSettings, NetworkCameraSettings
from payload_app.types import Modality

log = logging.getLogger(__name__)

_EVT_WRAP_US = 1 << 24
_MODALITY_CODE = {1: Modality.RGB, 2: Modality.THERMAL, 4: Modality.EVENT}


class RfpStream:
    """One RFP/1 connection (see the module doc). Thread-safe ``trigger``; ``close`` is idempotent."""

    def __init__(self, url: str, settings: NetworkCameraSettings, *, name: str,
                 on_events: Callable[[bytes], None] | None = None) -> None:
        self.family, self.address = rfp.parse_endpoint(url)
        self.url = url
        self.name = name
        self._s = settings
        self._on_events = on_events
        self._sock: socket.socket | None = None
        self._send_lock = threading.Lock()
        self._cond = threading.Condition()
        self._frames: OrderedDict[int, tuple[rfp.FrameHeader, np.ndarray]] = OrderedDict()
        self._error: BaseException | None = None
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self.clock = CameraClockFit()
        self.hello: tuple[int, int, int, Modality | None, str] | None = None

    def open(self) -> None:
        self.close()
        self._stop = threading.Event()
        self._error = None
        self.clock = CameraClockFit()
        sock = socket.socket(self.family, socket.SOCK_STREAM)
        sock.settimeout(self._s.connect_timeout_ms / 1000.0)
        try:
            sock.connect(self.address)  # type: ignore[arg-type]
            kind, payload = rfp.recv_message(sock)
            if kind != rfp.MsgType.HELLO or len(payload) < rfp.HELLO.size:
                raise rfp.ProtocolError(f"first message is {kind.name}, not HELLO")
            w, h, fmt, mod, n = rfp.HELLO.unpack_from(payload)
            name = payload[rfp.HELLO.size : rfp.HELLO.size + n].decode("utf-8", "replace")
            self.hello = (w, h, fmt, _MODALITY_CODE.get(mod), name)
        except (OSError, ConnectionError, rfp.ProtocolError) as exc:
            sock.close()
            raise CameraError(f"{self.name}: cannot open camera at {self.url}: {exc}") from exc
        sock.settimeout(None)
        if self.family == socket.AF_INET:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = sock
        self._threads = [threading.Thread(target=self._receive, name=f"rfp-rx-{self.name}", daemon=True),
                         threading.Thread(target=self._clock_loop, name=f"rfp-clock-{self.name}", daemon=True)]
        for t in self._threads:
            t.start()
        deadline = time.monotonic() + self._s.connect_timeout_ms / 1000.0
        # the first exchanges of the burst: one sample alone could carry a long (loaded) round trip
        while self.clock.samples_total < 8 and time.monotonic() < deadline and self._error is None:
            time.sleep(0.005)
        if not self.clock.ready:
            self.close()
            raise CameraError(f"{self.name}: no clock exchange answered within {self._s.connect_timeout_ms} ms")
        log.info("%s: RFP/1 camera %r at %s (%dx%d)", self.name, self.hello[4], self.url, self.hello[0], self.hello[1])

    def close(self) -> None:
        self._stop.set()
        sock, self._sock = self._sock, None
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=2.0)
        self._threads = []
        with self._cond:
            self._frames.clear()
            self._cond.notify_all()

    def _send(self, data: bytes) -> None:
        sock = self._sock
        if sock is None:
            raise CameraError(f"{self.name}: not open")
        try:
            with self._send_lock:
                sock.sendall(data)
        except OSError as exc:
            self._fail(exc)
            raise CameraError(f"{self.name}: send failed: {exc}") from exc

    def _fail(self, exc: BaseException) -> None:
        with self._cond:
            if self._error is None:
                self._error = exc
            self._cond.notify_all()

    def trigger(self, host_tag: int) -> None:
        """Fire the trigger line; the frame will carry ``host_tag``."""
        self._send(rfp.pack(rfp.MsgType.TRIGGER, rfp.TRIGGER.pack(host_tag & (2**64 - 1))))

    def _clock_loop(self) -> None:
        period_s = 1.0 / self._s.clock_rate_hz
        burst = 16  # converge quickly after (re)connecting
        while not self._stop.is_set():
            try:
                self._send(rfp.pack(rfp.MsgType.CLOCK_REQ, rfp.CLOCK_REQ.pack(time.monotonic_ns())))
            except CameraError:
                return
            burst -= 1
            self._stop.wait(0.01 if burst > 0 else period_s)

    def _receive(self) -> None:
        sock = self._sock
        assert sock is not None
        try:
            while not self._stop.is_set():
                kind, payload = rfp.recv_message(sock)
                if kind == rfp.MsgType.CLOCK_RESP:
                    t4 = time.monotonic_ns()
                    t1, t2, t3 = rfp.CLOCK_RESP.unpack(payload)
                    self.clock.add_exchange(t1, t2, t3, t4)
                elif kind == rfp.MsgType.FRAME:
                    header, image = rfp.unpack_frame(payload)
                    with self._cond:
                        self._frames[header.host_tag] = (header, image)
                        while len(self._frames) > 8:
                            self._frames.popitem(last=False)
                        self._cond.notify_all()
                elif kind == rfp.MsgType.EVENTS and self._on_events is not None:
                    self._on_events(payload)
        except (OSError, ConnectionError, rfp.ProtocolError) as exc:
            if not self._stop.is_set():
                log.warning("%s: RFP/1 stream failed: %s", self.name, exc)
                self._fail(exc)

    def wait_frame(self, host_tag: int, timeout_s: float) -> tuple[rfp.FrameHeader, np.ndarray]:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while host_tag not in self._frames:
                if self._error is not None:
                    raise CameraError(f"{self.name}: {self._error}")
                left = deadline - time.monotonic()
                if left <= 0:  # a busy camera ignores a trigger, as one in readout does: no reconnect
                    raise FrameUnavailable(f"{self.name}: no frame within {timeout_s * 1000:.0f} ms of the trigger")
                self._cond.wait(left)
            return self._frames.pop(host_tag)

    def check(self) -> None:
        if self._error is not None:
            raise CameraError(f"{self.name}: {self._error}")


class RfpFrameCamera:
    """An RGB or thermal RFP/1 camera behind the :class:`~payload_app.sensors.camera.Camera` protocol."""

    def __init__(self, url: str, modality: Modality, settings: NetworkCameraSettings, *, name: str = "") -> None:
        if modality not in (Modality.RGB, Modality.THERMAL):
            raise ValueError(f"RFP/1 frame camera modality must be RGB or THERMAL, got {modality!r}")
        self.modality: Modality = modality
        self.name = name or modality.names()[0]
        self._s = settings
        self.stream = RfpStream(url, settings, name=self.name)
        self._seq = 0

    def open(self) -> None:
        self.stream.open()
        self._seq = 0

    def close(self) -> None:
        self.stream.close()

    def read(self, t_trigger_mono_ns: int) -> RawFrame:
        self.stream.trigger(t_trigger_mono_ns)
        header, image = self.stream.wait_frame(t_trigger_mono_ns, self._s.frame_timeout_ms / 1000.0)
        t_mono = self.stream.clock.local_ns(header.t_exposure_mid_cam_ns)
        if t_mono is None:
            raise CameraError(f"{self.name}: camera clock not synchronised")
        if self.modality == Modality.RGB and header.pixfmt != rfp.PixFmt.RGB8:
            raise CameraError(f"{self.name}: RGB camera sent {header.pixfmt.name} frames")
        if self.modality == Modality.THERMAL and header.pixfmt == rfp.PixFmt.RGB8:
            raise CameraError(f"{self.name}: thermal camera sent RGB8 frames (GRAY8 or Y16 expected)")
        frame = RawFrame(self.modality, t_mono, image, self._seq)
        self._seq += 1
        return frame


class RfpEventCamera:
    """The RFP/1 event camera: trigger line + EVT 3.0 over the stream into :class:`EventCamera`."""

    modality = Modality.EVENT

    def __init__(self, url: str, settings: NetworkCameraSettings, event: EventCameraSettings, *,
                 name: str = "event") -> None:
        self.name = name
        self._s = settings
        self.stream = RfpStream(url, settings, name=name, on_events=self._on_events)
        self._pipe_w: int | None = None
        self._evt_base_us: int | None = None
        self.events = EventCamera(event, opener=self._open_pipe, name=name, sensor_offset_ns=self._offset_ns)

    def _open_pipe(self) -> BinaryIO:
        r, w = os.pipe()
        os.set_blocking(w, True)
        self._pipe_w = w
        return os.fdopen(r, "rb", buffering=0)

    def _on_events(self, data: bytes) -> None:
        w = self._pipe_w
        if w is not None:
            with contextlib.suppress(OSError):
                os.write(w, data)

    def _offset_ns(self, decoded_us: int) -> int | None:
        """local ns - decoded EVT µs * 1000, resolving which 24-bit wrap the decoder's time is in."""
        clock = self.stream.clock
        now_local = time.monotonic_ns()
        probe_cam = clock.local_ns(0)
        if probe_cam is None:
            return None
        # camera ns of "now" (slope ~ 1): invert local = f(cam) by one Newton step from cam = now - f(0)
        cam_now = now_local - probe_cam
        cam_now += now_local - (clock.local_ns(cam_now) or now_local)
        if self._evt_base_us is None:
            wraps = round((cam_now // 1000 - decoded_us) / _EVT_WRAP_US)
            self._evt_base_us = wraps * _EVT_WRAP_US
        cam_ns = (decoded_us + self._evt_base_us) * 1000
        local = clock.local_ns(cam_ns)
        return None if local is None else local - decoded_us * 1000

    def align_window(self, offset_ns: int) -> None:
        """See :class:`~payload_app.sensors.camera.WindowedCamera` (the EVT 3.0 windows)."""
        self.events.align_window(offset_ns)

    def centre_window(self, t_trigger_mono_ns: int, t_centre_mono_ns: int) -> None:
        """See :class:`~payload_app.sensors.camera.WindowedCamera`."""
        self.events.centre_window(t_trigger_mono_ns, t_centre_mono_ns)

    def open(self) -> None:
        self._evt_base_us = None
        self.events.close()
        self.events.open()  # the pipe first: the stream's first bytes are the EVT 3.0 header
        try:
            self.stream.open()
        except CameraError:
            self.events.close()
            raise

    def close(self) -> None:
        self.stream.close()
        self.events.close()
        if self._pipe_w is not None:
            with contextlib.suppress(OSError):
                os.close(self._pipe_w)
            self._pipe_w = None

    def read(self, t_trigger_mono_ns: int) -> RawFrame:
        self.stream.check()
        self.stream.trigger(t_trigger_mono_ns)
        try:
            return self.events.read(t_trigger_mono_ns)
        except FrameUnavailable:
            raise
        except CameraError as exc:
            self.stream.check()  # a broken stream: reconnect
            raise FrameUnavailable(str(exc)) from exc  # only slow (a window not rendered yet)
