"""The simulated camera rig: RGB, thermal (Y16) and event cameras serving RFP/1 streams.

Each camera listens on its own socket (``tcp:127.0.0.1:PORT``; port 0 picks a free one) and
serves one client at a time, as a network camera does. Its clock is its own: a
:class:`SimCameraClock` with an offset and a skew against the host's ``time.monotonic_ns()``.

Trigger line: a ``TRIGGER`` message starts an exposure at its receipt. The triggers of one edge
(the same host tag on the three streams; untagged ones within ``group_ms``) are one shared
exposure (one hardware line wired to all three), however late the slowest arrives: the scene
is rendered once at the exposure mid-time ``receipt + latency`` of the first and each camera
stamps that instant in its own clock. The event camera streams EVT 3.0 (time base: its clock in
microseconds): for each exposure the simulated DVS's own events of the ``event_window_ms`` window
centred on it (their times kept, in the camera's clock), with background-activity noise at
``background_hz`` in between (the sensor is only simulated inside the windows). Between
exposures it keeps streaming that noise as a DVS does, every ``BACKGROUND_PERIOD_S`` up to half
a window plus 1 ms before now (no later exposure's window can start before that), so a reader
whose window ends a little after an exposure's batch waits milliseconds, not for the next
exposure.

Delivery is physical, not the renderer's: a frame leaves the camera ``exposure_ms / 2 +
readout_ms`` after its exposure mid-time, an event window 2 ms after it closes, never sooner.

Render ahead (``render_ahead``): a renderer takes far longer than a camera's readout, so while a
periodic line is idle the rig renders the exposure its next edge will start
(:class:`~sitl.cameras.cadence.TriggerCadence`), ``ahead_guard_ms`` after the edge's predicted
receipt plus latency. It renders just in time, starting the p90 of the recent render times plus
``ahead_margin_ms`` before the edge: on a shared machine the payload has then finished with the
frames before (its detector and the renderer do not compete for the cores). The edge adopts
that exposure when it falls between its own ``receipt + latency`` and ``ahead_max_delay_ms``
after it: never before the edge, so the trigger-to-exposure
delay varies within that span, as a camera exposing on its next internal line tick does, and
every camera still stamps the instant really rendered. Otherwise (a late or early edge, or the
vehicle's future path changed since: ``world_revision``) the edge renders afresh as without
render ahead, and ``discard`` is told the unused exposure time.

Truth: :attr:`CameraRig.exposures` lists every shared exposure (host-clock exposure time, the
host tags of the triggers that joined it) for the frame-to-pose error.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from payload_app.sensors import rfp
from payload_app.sensors.events import EventArrays
from sitl.cameras.cadence import TriggerCadence
from sitl.cameras.evt3_encode import Evt3Encoder, background_events, metavision_header

log = logging.getLogger(__name__)

Render = Callable[[int], tuple[np.ndarray, np.ndarray, EventArrays]]
"""``render(t_exposure_mono_ns) -> (rgb (H, W, 3) uint8, thermal (H, W) uint16, events)``; the
events' ``t_us`` are microseconds from the exposure mid-time, within +- half the event window."""

_MODALITY_CODE = {"rgb": 1, "thermal": 2, "event": 4}
EVENT_TAIL_US = 2000
"""Noise events sent past each event window's end: the payload sees the window close."""
BACKGROUND_PERIOD_S = 0.005
"""Between exposures the event camera sends its background noise this often."""


@dataclass(frozen=True)
class SimCameraClock:
    """A free-running camera clock: ``cam_ns = offset_ns + mono + skew_ppm * 1e-6 * (mono - epoch)``."""

    offset_ns: int
    skew_ppm: float
    epoch_mono_ns: int

    def cam_ns(self, t_mono_ns: int) -> int:
        return self.offset_ns + t_mono_ns + round(self.skew_ppm * 1e-6 * (t_mono_ns - self.epoch_mono_ns))

    def now_ns(self) -> int:
        return self.cam_ns(time.monotonic_ns())


@dataclass
class Exposure:
    """One shared exposure: when (host clock) and which triggers (host tag per camera) joined it."""

    t_receipt_mono_ns: int
    t_exposure_mono_ns: int
    tags: dict[str, int] = field(default_factory=dict)
    frames: tuple[np.ndarray, np.ndarray, EventArrays] | None = None
    ready: threading.Event = field(default_factory=threading.Event)
    world_revision: object = None
    """What ``world_revision()`` said when a render ahead began (None otherwise)."""


class CameraRig:
    """The three simulated cameras (see the module doc). ``start()`` listens, ``stop()`` closes."""

    def __init__(self, render: Render, *, shape_hw: tuple[int, int], latency_ms: float = 2.0,
                 group_ms: float = 500.0, exposure_ms: float = 5.0, event_window_ms: float = 33.3,
                 readout_ms: float = 8.0, background_hz: float = 2000.0, seed: int = 0,
                 host: str = "127.0.0.1", ports: dict[str, int] | None = None,
                 clocks: dict[str, SimCameraClock] | None = None, render_ahead: bool = True,
                 ahead_guard_ms: float = 6.0, ahead_max_delay_ms: float = 16.0, ahead_margin_ms: float = 25.0,
                 world_revision: Callable[[], object] | None = None,
                 discard: Callable[[int], None] | None = None) -> None:
        if not 0 <= ahead_guard_ms <= ahead_max_delay_ms:
            raise ValueError(f"need 0 <= ahead_guard_ms ({ahead_guard_ms}) <= ahead_max_delay_ms "
                             f"({ahead_max_delay_ms})")
        self._render = render
        self.shape_hw = shape_hw
        self.latency_ns = round(latency_ms * 1e6)
        self.group_ns = round(group_ms * 1e6)
        self.exposure_ns = round(exposure_ms * 1e6)
        self.readout_ns = round(readout_ms * 1e6)
        self.event_window_us = round(event_window_ms * 1000)
        self.render_ahead = render_ahead
        self.ahead_guard_ns = round(ahead_guard_ms * 1e6)
        self.ahead_max_delay_ns = round(ahead_max_delay_ms * 1e6)
        self.ahead_margin_ns = round(ahead_margin_ms * 1e6)
        self._render_wall_ns: deque[int] = deque(maxlen=20)
        self._world_revision = world_revision or (lambda: None)
        self._discard = discard
        self.background_hz = background_hz
        self._rng = np.random.default_rng([seed, 5150])
        epoch = time.monotonic_ns()
        rng = np.random.default_rng([seed, 5151])
        self.clocks = clocks or {
            name: SimCameraClock(int(rng.integers(10**11, 10**13)), float(rng.uniform(-80, 80)), epoch)
            for name in ("rgb", "thermal", "event")
        }
        self._host = host
        self._ports = ports or {}
        self._servers: dict[str, _CameraServer] = {}
        self._lock = threading.Lock()
        self._render_lock = threading.Lock()
        self.exposures: list[Exposure] = []
        self.renders = 0
        self.ahead_edges = {"used": 0, "late": 0, "early": 0, "path_changed": 0, "none": 0}
        """Edges by what became of the render ahead: ``used`` (adopted); rendered afresh because the
        edge came too ``late`` or too ``early`` for it, because the vehicle's ``path_changed``, or
        because there was ``none`` (no cadence yet, or no render ahead started)."""
        self._cadence = TriggerCadence()
        self._ahead: Exposure | None = None
        self._unused: list[Exposure] = []
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._ahead_thread: threading.Thread | None = None

    @property
    def urls(self) -> dict[str, str]:
        """``tcp:HOST:PORT`` of each camera (after ``start``)."""
        return {name: f"tcp:{self._host}:{srv.port}" for name, srv in self._servers.items()}

    def has_client(self, camera: str) -> bool:
        """Whether ``camera`` (rgb, thermal, event) is serving a client now."""
        return self._servers[camera].client_connected

    def start(self) -> CameraRig:
        for name in ("rgb", "thermal", "event"):
            srv = _CameraServer(self, name, self._host, self._ports.get(name, 0))
            srv.start()
            self._servers[name] = srv
        if self.render_ahead:
            self._ahead_thread = threading.Thread(target=self._render_ahead_loop, name="cam-ahead", daemon=True)
            self._ahead_thread.start()
        return self

    def stop(self) -> None:
        for srv in self._servers.values():
            srv.stop()
        self._stopping.set()
        self._wake.set()
        if self._ahead_thread is not None:
            self._ahead_thread.join(timeout=5.0)

    def __enter__(self) -> CameraRig:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def join_exposure(self, camera: str, host_tag: int, t_receipt_mono_ns: int) -> Exposure:
        """The shared exposure a trigger received now belongs to (a new one after ``group_ms``)."""
        with self._lock:
            # the same host tag on all three streams is one edge of the shared line; untagged
            # triggers (tag 0) group by arrival time
            last = next((e for e in reversed(self.exposures[-8:]) if host_tag and host_tag in e.tags.values()), None)
            if last is None and host_tag == 0 and self.exposures:
                last = self.exposures[-1]
                if t_receipt_mono_ns - last.t_receipt_mono_ns > self.group_ns:
                    last = None
            if last is None or camera in last.tags:
                last = self._adopt_ahead(t_receipt_mono_ns) or Exposure(t_receipt_mono_ns,
                                                                         t_receipt_mono_ns + self.latency_ns)
                self.exposures.append(last)
                if len(self.exposures) > 100_000:
                    del self.exposures[:10_000]
                self._cadence.observe(t_receipt_mono_ns)
                self._wake.set()
            last.tags[camera] = host_tag
            return last

    def _adopt_ahead(self, t_receipt_mono_ns: int) -> Exposure | None:
        """The exposure rendered ahead, if this edge may take it (see the module doc); caller holds the lock."""
        ahead, self._ahead = self._ahead, None
        if ahead is None:
            if self.render_ahead:
                self.ahead_edges["none"] += 1
            return None
        delay_ns = ahead.t_exposure_mono_ns - (t_receipt_mono_ns + self.latency_ns)
        outcome = ("late" if delay_ns < 0 else "early" if delay_ns > self.ahead_max_delay_ns
                   else "path_changed" if ahead.world_revision != self._world_revision() else "used")
        self.ahead_edges[outcome] += 1
        if outcome == "used":
            ahead.t_receipt_mono_ns = t_receipt_mono_ns
            return ahead
        self._unused.append(ahead)
        return None

    @property
    def ahead_used(self) -> int:
        """Edges that adopted the exposure rendered ahead for them."""
        return self.ahead_edges["used"]

    @property
    def ahead_missed(self) -> int:
        """Renders ahead that no edge could adopt (the edge rendered afresh)."""
        return self.ahead_edges["late"] + self.ahead_edges["early"] + self.ahead_edges["path_changed"]

    def frames_of(self, exposure: Exposure) -> tuple[np.ndarray, np.ndarray, EventArrays]:
        """The rendered images of ``exposure`` (the first to ask renders; others wait)."""
        if exposure.ready.is_set():  # rendered (ahead): no need to wait for a render in progress
            assert exposure.frames is not None
            return exposure.frames
        with self._render_lock:
            if exposure.frames is None:
                t0 = time.monotonic_ns()
                exposure.frames = self._render(exposure.t_exposure_mono_ns)
                self._render_wall_ns.append(time.monotonic_ns() - t0)
                self.renders += 1
                exposure.ready.set()
            return exposure.frames

    def _render_lead_ns(self) -> int:
        """How long before an edge a render ahead starts: p90 of the recent render times plus the margin."""
        recent = list(self._render_wall_ns)
        return (int(np.percentile(recent, 90)) if recent else 0) + self.ahead_margin_ns

    def _render_ahead_loop(self) -> None:
        """After each edge's frames are rendered, render the next edge's exposure while the line is idle."""
        while True:
            self._wake.wait()
            self._wake.clear()
            if self._stopping.is_set():
                return
            self._tell_unused()
            with self._lock:
                current = self.exposures[-1] if self.exposures else None
            if current is None or not current.ready.wait(timeout=2.0):
                continue  # no camera asked for this edge's frames (no client): nothing to get ahead of
            edge_ns = self._cadence.next_edge_ns()
            if edge_ns is None:
                continue
            t_exposure = edge_ns + self.latency_ns + self.ahead_guard_ns
            wait_ns = edge_ns - self._render_lead_ns() - time.monotonic_ns()
            if wait_ns > 0 and self._wake.wait(wait_ns / 1e9):
                self._wake.set()  # an edge (or stop) came first: handle it at the top
                continue
            ahead = Exposure(0, t_exposure, world_revision=self._world_revision())
            with self._lock:
                if self.exposures[-1] is not current or t_exposure <= current.t_exposure_mono_ns:
                    continue  # a newer edge came meanwhile: it wakes this loop again
                self._ahead = ahead
            try:
                self.frames_of(ahead)
            except Exception:  # a render ahead is an optimisation: the edge renders afresh
                log.exception("camera rig: render ahead at %d ns failed", t_exposure)
                with self._lock:
                    if self._ahead is ahead:
                        self._ahead = None
                    if ahead in self._unused:
                        self._unused.remove(ahead)
            self._tell_unused()

    def _tell_unused(self) -> None:
        """Report the finished renders ahead that no edge adopted (``discard``)."""
        with self._lock:
            done = [e for e in self._unused if e.ready.is_set()]
            self._unused = [e for e in self._unused if not e.ready.is_set()]
        if self._discard is not None:
            for e in done:
                self._discard(e.t_exposure_mono_ns)

    def available_ns(self, camera: str, exposure: Exposure) -> int:
        """Host time at which ``camera``'s data of ``exposure`` physically exists (see the module doc)."""
        if camera == "event":
            return exposure.t_exposure_mono_ns + (self.event_window_us // 2 + EVENT_TAIL_US) * 1000
        return exposure.t_exposure_mono_ns + self.exposure_ns // 2 + self.readout_ns

    def background_batch(self, start_us: int, end_us: int) -> tuple[np.ndarray, ...]:
        """Background noise alone over ``[start_us, end_us)`` (camera µs): the stream between windows."""
        with self._lock:
            return background_events(self.shape_hw, start_us, end_us, self.background_hz, self._rng)

    def event_batch(self, events: EventArrays, centre_cam_us: int, cursor_us: int
                    ) -> tuple[tuple[np.ndarray, ...], int]:
        """Background noise from ``cursor_us`` to the window, the window's ``events`` (``t_us``
        relative to ``centre_cam_us``, the exposure in the camera's clock; those before the cursor,
        already streamed time, are dropped), noise to its end plus 2 ms; returns the time-sorted
        arrays and the new cursor."""
        start = centre_cam_us - self.event_window_us // 2
        end = start + self.event_window_us
        t0 = max(start, cursor_us)
        t = events.t_us.astype(np.int64) + centre_cam_us
        keep = (t >= t0) & (t < max(t0 + 1, end))
        win = (events.x[keep].astype(np.int64), events.y[keep].astype(np.int64), events.p[keep].astype(np.int64),
               t[keep])
        with self._lock:
            rng = self._rng
            lead = background_events(self.shape_hw, cursor_us, t0, self.background_hz, rng)
            tail = background_events(self.shape_hw, max(t0 + 1, end), end + EVENT_TAIL_US, self.background_hz, rng)
        parts = [lead, win, tail]
        arrays = tuple(np.concatenate([p[i] for p in parts]) for i in range(4))
        if arrays[3].size > 1 and np.any(np.diff(arrays[3]) < 0):  # the parts cover disjoint, ordered spans
            order = np.argsort(arrays[3], kind="stable")
            arrays = tuple(a[order] for a in arrays)
        return arrays, end + EVENT_TAIL_US


class _CameraServer:
    """One camera's listening socket and its client connection thread."""

    def __init__(self, rig: CameraRig, name: str, host: str, port: int) -> None:
        self.rig = rig
        self.name = name
        self.clock = rig.clocks[name]
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listener.bind((host, port))
        self._listener.listen(1)
        self.port = int(self._listener.getsockname()[1])
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=f"cam-{name}", daemon=True)
        self._client: socket.socket | None = None
        self.frames_sent = 0

    @property
    def client_connected(self) -> bool:
        return self._client is not None

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        with contextlib.suppress(OSError):
            self._listener.close()
        client = self._client
        if client is not None:
            with contextlib.suppress(OSError):
                client.shutdown(socket.SHUT_RDWR)
        self._thread.join(timeout=2.0)

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._client = client
            try:
                _Connection(self, client).run()
            except (OSError, ConnectionError, rfp.ProtocolError) as exc:
                log.info("camera %s: client left (%s)", self.name, exc)
            finally:
                with contextlib.suppress(OSError):
                    client.close()
                self._client = None


class _Connection:
    """One client session. Its reader answers clock requests and takes triggers the moment they
    arrive; a worker renders and encodes; a sender writes everything out in order. The reader
    never sends, so a large frame waiting on a slow client cannot delay a trigger's receipt (a
    camera's trigger input does not wait for its data link)."""

    OUTBOX_LIMIT = 64
    """Messages queued for a client that has stopped reading before the camera drops it."""

    def __init__(self, server: _CameraServer, sock: socket.socket) -> None:
        self.server = server
        self.sock = sock
        self.rig = server.rig
        self.clock = server.clock
        self._seq = 0
        self._encoder = Evt3Encoder()
        self._cursor_us: int | None = None
        self._work: list[tuple[int, int, Exposure]] = []
        self._cond = threading.Condition()
        self._closed = False
        self._outbox: deque[bytes | tuple[int, int]] = deque()
        """Messages to send; ``(t1, t2)`` is a clock reply, stamped ``t3`` when it is sent."""

    def send(self, data: bytes | tuple[int, int]) -> None:
        with self._cond:
            if len(self._outbox) >= self.OUTBOX_LIMIT:
                raise OSError(f"client has not read {len(self._outbox)} messages")
            self._outbox.append(data)
            self._cond.notify_all()

    def run(self) -> None:
        h, w = self.rig.shape_hw
        name = f"SITL {self.server.name}".encode()
        fmt = {"rgb": rfp.PixFmt.RGB8, "thermal": rfp.PixFmt.Y16, "event": rfp.PixFmt.GRAY8}[self.server.name]
        self.send(rfp.pack(rfp.MsgType.HELLO, rfp.HELLO.pack(w, h, int(fmt), _MODALITY_CODE[self.server.name],
                                                            len(name)) + name))
        if self.server.name == "event":
            self._cursor_us = self.clock.now_ns() // 1000
            self.send(rfp.pack(rfp.MsgType.EVENTS, metavision_header(w, h)))
        threads = [threading.Thread(target=self._worker, name=f"cam-{self.server.name}-work", daemon=True),
                   threading.Thread(target=self._sender, name=f"cam-{self.server.name}-tx", daemon=True)]
        for thread in threads:
            thread.start()
        try:
            while True:
                kind, payload = rfp.recv_message(self.sock)
                t_rx_mono = time.monotonic_ns()
                if kind == rfp.MsgType.CLOCK_REQ:
                    (t1,) = rfp.CLOCK_REQ.unpack(payload)
                    self.send((t1, self.clock.cam_ns(t_rx_mono)))
                elif kind == rfp.MsgType.TRIGGER:
                    (tag,) = rfp.TRIGGER.unpack(payload)
                    exposure = self.rig.join_exposure(self.server.name, tag, t_rx_mono)
                    with self._cond:
                        self._work.append((tag, self.clock.cam_ns(t_rx_mono), exposure))
                        self._cond.notify_all()
        finally:
            with self._cond:
                self._closed = True
                self._cond.notify_all()
            for thread in threads:
                thread.join(timeout=5.0)

    def _sender(self) -> None:
        while True:
            with self._cond:
                while not self._outbox and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                item = self._outbox.popleft()
            if isinstance(item, tuple):  # a clock reply leaves now: t3 is this instant
                item = rfp.pack(rfp.MsgType.CLOCK_RESP, rfp.CLOCK_RESP.pack(item[0], item[1], self.clock.now_ns()))
            try:
                self.sock.sendall(item)
            except OSError as exc:
                self._drop_client(f"send failed: {exc}")
                return

    def _drop_client(self, why: str) -> None:
        """End the session from the worker or sender: the reader sees the end and closes it."""
        log.info("camera %s: dropping the client: %s", self.server.name, why)
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)

    def _worker(self) -> None:
        streams = self.server.name == "event"
        while True:
            # before looking for work: a trigger that comes after this instant exposes after it,
            # so its window starts after this instant less half a window
            t_quiet_mono_ns = time.monotonic_ns() - (self.rig.event_window_us // 2 + 1000) * 1000
            with self._cond:
                if not self._work and not self._closed:
                    self._cond.wait(BACKGROUND_PERIOD_S if streams else None)
                if self._closed:
                    return
                job = self._work.pop(0) if self._work else None
                if len(self._work) > 2:  # the client triggers faster than we render: newest wins
                    self._work = self._work[-2:]
            try:
                if job is not None:
                    self._deliver(*job)
                elif streams:
                    self._stream_background(t_quiet_mono_ns)
            except (OSError, ValueError) as exc:
                self._drop_client(str(exc))
                return

    def _stream_background(self, t_until_mono_ns: int) -> None:
        """The event camera's background noise from its cursor up to ``t_until_mono_ns`` (host clock)."""
        until_us = self.clock.cam_ns(t_until_mono_ns) // 1000
        if self._cursor_us is None or until_us <= self._cursor_us:
            return
        x, y, p, t = self.rig.background_batch(self._cursor_us, until_us)
        self._cursor_us = until_us
        if len(t):
            self.send(rfp.pack(rfp.MsgType.EVENTS, self._encoder.encode(x, y, p, t)))

    def _deliver(self, tag: int, t_trig_cam: int, exposure: Exposure) -> None:
        """Encode this camera's data of ``exposure``, then send it once it physically exists."""
        rgb, thermal, events = self.rig.frames_of(exposure)
        t_exp_cam = self.clock.cam_ns(exposure.t_exposure_mono_ns)
        if self.server.name == "event":
            assert self._cursor_us is not None
            (x, y, p, t), self._cursor_us = self.rig.event_batch(events, t_exp_cam // 1000, self._cursor_us)
            message = rfp.pack(rfp.MsgType.EVENTS, self._encoder.encode(x, y, p, t))
        else:
            image = rgb if self.server.name == "rgb" else thermal
            h, w = image.shape[:2]
            header = rfp.FrameHeader(self._seq, tag, t_trig_cam, t_exp_cam, self.rig.exposure_ns, w, h,
                                     rfp.pixfmt_of(image), w * image.itemsize * (3 if image.ndim == 3 else 1))
            message = rfp.pack_frame(header, image)
        wait_ns = self.rig.available_ns(self.server.name, exposure) - time.monotonic_ns()
        if wait_ns > 0:
            time.sleep(wait_ns / 1e9)  # the exposure (or the event window) is not over yet
        self.send(message)
        if self.server.name != "event":
            self._seq += 1
            self.server.frames_sent += 1
