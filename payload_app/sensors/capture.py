"""One capture thread per camera: triggered reads, reconnect with backoff, health counters.

The frame source posts each trigger with :meth:`CaptureThread.request` (never blocks). The
request slot holds one trigger, latest wins: if the camera is still busy when a newer trigger
arrives, the older waiting one is dropped (counted) and answered empty so nobody waits for it.
Every request is answered exactly once through ``deliver(trigger_seq, frame_or_None)``, called
from the capture thread.

A :class:`~payload_app.sensors.camera.CameraError` (or any other exception from a driver)
marks the camera disconnected; it is closed and re-opened with exponential backoff
(``retry_initial_s`` doubling up to ``retry_max_s``). Meanwhile requests are answered empty
at once, so frame sets continue, degraded, without waiting for the timeout. A
:class:`~payload_app.sensors.camera.FrameUnavailable` only answers that one trigger empty.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from payload_app.sensors.camera import Camera, CameraError, FrameUnavailable, RawFrame
from payload_app.sensors.settings import CaptureSettings
from payload_app.types import Modality

log = logging.getLogger(__name__)

Deliver = Callable[[int, Modality, "RawFrame | None"], None]


@dataclass(frozen=True)
class CameraHealth:
    """A snapshot of one camera's state and counters.

    ``frames``: frames delivered; ``drops``: triggers it missed (busy, or frame too late);
    ``errors``: failed reads/opens; ``retries``: reconnect attempts; ``next_retry_in_s``:
    seconds to the next attempt while disconnected. Times are local monotonic.
    """

    name: str
    modality: Modality
    connected: bool
    frames: int
    drops: int
    errors: int
    retries: int
    last_error: str | None
    last_frame_mono_ns: int | None
    next_retry_in_s: float | None
    last_skew_ms: float | None = None
    """Exposure time of the last frame minus its trigger time, ms (latency compensation included)."""


class CaptureThread:
    """Runs one :class:`Camera` in a daemon thread (see module doc)."""

    def __init__(self, camera: Camera, deliver: Deliver, settings: CaptureSettings, name: str | None = None) -> None:
        self.camera = camera
        self.name = name or getattr(camera, "name", None) or camera.modality.names()[0]
        self._deliver = deliver
        self._s = settings
        self._cond = threading.Condition()
        self._request: tuple[int, int] | None = None
        self._stopping = False
        self._thread: threading.Thread | None = None
        self._connected = False
        self._backoff_s = settings.retry_initial_s
        self._next_retry_mono = 0.0
        self._frames = self._drops = self._errors = self._retries = 0
        self._last_error: str | None = None
        self._last_frame_ns: int | None = None
        self._last_skew_ms: float | None = None

    # -- control (any thread) -----------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name=f"capture-{self.name}", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.warning("%s: capture thread did not stop within %.1f s", self.name, timeout_s)

    def request(self, trigger_seq: int, t_trigger_mono_ns: int) -> None:
        with self._cond:
            replaced = self._request
            self._request = (trigger_seq, t_trigger_mono_ns)
            if replaced is not None:
                self._drops += 1
            self._cond.notify()
        if replaced is not None:
            self._deliver(replaced[0], self.camera.modality, None)

    def count_late(self) -> None:
        """The frame source got this camera's frame after its frame set was assembled."""
        with self._cond:
            self._drops += 1

    def health(self) -> CameraHealth:
        with self._cond:
            wait = max(0.0, self._next_retry_mono - time.monotonic()) if not self._connected else None
            return CameraHealth(
                self.name, self.camera.modality, self._connected, self._frames, self._drops, self._errors,
                self._retries, self._last_error, self._last_frame_ns, wait, self._last_skew_ms,
            )  # fmt: skip

    # -- the thread ---------------------------------------------------------------------------
    def _fail(self, what: str, exc: BaseException) -> None:
        with self._cond:
            self._connected = False
            self._errors += 1
            self._last_error = f"{what}: {exc}"
            self._next_retry_mono = time.monotonic() + self._backoff_s
            self._backoff_s = min(self._backoff_s * 2.0, self._s.retry_max_s)
        retry_in_s = self._next_retry_mono - time.monotonic()
        log.warning("%s: %s failed (%s); retry in %.1f s", self.name, what, exc, retry_in_s)
        try:
            self.camera.close()
        except Exception:  # a broken driver must not take the thread down
            log.exception("%s: close failed", self.name)

    def _try_open(self) -> None:
        with self._cond:
            if self._next_retry_mono:  # not the first attempt
                self._retries += 1
        try:
            self.camera.open()
        except Exception as exc:
            self._fail("open", exc)
            return
        with self._cond:
            self._connected = True
            self._backoff_s = self._s.retry_initial_s
        log.info("%s: connected", self.name)

    def _run(self) -> None:
        while True:
            with self._cond:
                if self._stopping:
                    break
                due_open = not self._connected and time.monotonic() >= self._next_retry_mono
            if due_open:
                self._try_open()
            with self._cond:
                if self._request is None and not self._stopping:
                    wait = 0.1 if self._connected else max(0.0, min(0.1, self._next_retry_mono - time.monotonic()))
                    self._cond.wait(wait)
                request, self._request = self._request, None
                connected = self._connected
            if request is None:
                continue
            seq, t_ns = request
            frame: RawFrame | None = None
            if connected:
                try:
                    frame = self.camera.read(t_ns)
                except FrameUnavailable as exc:
                    with self._cond:
                        self._last_error = str(exc)
                except (CameraError, Exception) as exc:  # any driver failure means: reconnect
                    self._fail("read", exc)
                else:
                    with self._cond:
                        self._frames += 1
                        self._last_frame_ns = frame.t_mono_ns
                        self._last_skew_ms = (frame.t_mono_ns - t_ns) / 1e6
            self._deliver(seq, self.camera.modality, frame)
        try:
            self.camera.close()
        except Exception:
            log.exception("%s: close failed", self.name)
