"""The event camera as a :class:`~payload_app.sensors.camera.Camera`: EVT 3.0 in, polarity frames out.

For each trigger the events of one window are binned into an (H, W) uint8 frame (encoding in
:mod:`payload_app.sensors.events`); the frame's ``t_mono_ns`` is the window's centre. The centre is,
best first:

* the exposure the frame cameras stamped for this very trigger
  (:meth:`EventCamera.centre_window`, told by the frame source as their frames arrive). A read
  whose window closed before they answered waits up to ``CENTRE_WAIT_S`` (and its own deadline)
  for that stamp while the frame cameras are answering (one stamp told within the last
  ``TELLING_S``): the frame set cannot be complete before they answer anyway, so the wait costs
  the set no latency, and a loaded host that delivers a readout late still gets the right events;
* the trigger plus the offset of :meth:`EventCamera.align_window` (the frame cameras' recent
  median exposure lag, which the frame source measures; 0 until set).

A camera that exposes when it can rather than at a fixed lag (a free-running or render-ahead one:
the lag varies by several milliseconds from one trigger to the next) thus still gets the events of
the instant its RGB and thermal images show.

Sensor clock -> local time (``clock`` setting):

* ``arrival`` (live stream): ``offset = min over chunks(t_mono_at_read - t_sensor_newest)``,
  the least-delayed arrival seen; an event at sensor time ``s`` happened at local
  ``s + offset - latency``, ``latency`` being the calibration's transport latency.
* ``replay`` (recording): the first event is put at the start of the first trigger's window,
  and sensor time then advances with local time.
* ``auto``: ``replay`` for a regular file, ``arrival`` for a FIFO, pipe or device.
* external (``sensor_offset_ns`` given, e.g. an RFP/1 network camera's clock exchange): the
  offset comes from the caller for each window, ``sensor_offset_ns(newest_decoded_us)``.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from payload_app.sensors.camera import CameraError, RawFrame
from payload_app.sensors.events import EventBuffer, EventWindow, bin_polarity
from payload_app.sensors.evt3_stream import Evt3FormatError, Evt3Reader
from payload_app.sensors.settings import EventCameraSettings
from payload_app.types import Modality

_CENTRES_KEPT = 16
"""Exposure centres kept per event camera (the triggers in flight at once are far fewer)."""
CENTRE_WAIT_S = 0.1
"""How long a read whose window is complete waits for its trigger's exposure stamp (s): well over a
readout delayed by a loaded host, well under a trigger period, so a trigger the frame cameras
miss costs the event camera no next trigger."""
TELLING_S = 1.0
"""The frame cameras count as answering while their last exposure stamp is this recent (s): a read
waits for its own stamp only then, so dead frame cameras do not slow the event camera down."""


class SensorClock:
    """Maps local ``time.monotonic_ns()`` to sensor microseconds (see module doc)."""

    def __init__(self, mode: str, latency_ns: int = 0) -> None:
        if mode not in ("arrival", "replay", "external"):
            raise ValueError(f"event clock mode {mode!r}; allowed: arrival, replay, external")
        self.mode = mode
        self.latency_ns = latency_ns
        self.offset_ns: int | None = None
        """local_ns = sensor_us * 1000 + offset_ns - latency_ns, once known."""

    def observe_arrival(self, t_mono_ns: int, newest_sensor_us: int) -> None:
        if self.mode == "arrival":
            offset = t_mono_ns - newest_sensor_us * 1000
            self.offset_ns = offset if self.offset_ns is None else min(self.offset_ns, offset)

    def anchor_replay(self, first_sensor_us: int, window_start_mono_ns: int) -> None:
        if self.mode == "replay" and self.offset_ns is None:
            self.offset_ns = window_start_mono_ns - first_sensor_us * 1000 + self.latency_ns

    def sensor_us(self, t_mono_ns: int) -> int | None:
        if self.offset_ns is None:
            return None
        return (t_mono_ns + self.latency_ns - self.offset_ns) // 1000


def open_device(path: str) -> BinaryIO:
    """Open a ``.raw`` file, FIFO or character device for unbuffered binary reading."""
    p = Path(path)
    if not p.exists():
        raise CameraError(f"event device {path!r} does not exist")
    try:
        return open(p, "rb", buffering=0)
    except OSError as exc:
        raise CameraError(f"cannot open event device {path!r}: {exc}") from exc


class EventCamera:
    """An EVT 3.0 event source implementing the Camera protocol.

    ``opener`` returns a fresh binary stream on each ``open()`` (default: open
    ``settings.device``); tests pass a pipe or an in-memory file.
    """

    modality = Modality.EVENT

    def __init__(
        self,
        settings: EventCameraSettings,
        *,
        latency_ns: int = 0,
        opener: Callable[[], BinaryIO] | None = None,
        name: str = "event",
        sensor_offset_ns: Callable[[int], int | None] | None = None,
    ) -> None:
        self._s = settings
        self.name = name
        self._latency_ns = latency_ns
        self._opener = opener or (lambda: open_device(settings.device))
        self._window_us = max(1, round(settings.window_ms * 1000.0))
        self._stream: BinaryIO | None = None
        self._reader: Evt3Reader | None = None
        self._buffer = EventBuffer()
        self._clock = SensorClock("replay", latency_ns)
        self._eof = False
        self._seq = 0
        self._sensor_offset_ns = sensor_offset_ns
        self._window_offset_ns = 0
        self._centres: OrderedDict[int, int] = OrderedDict()
        """Trigger time -> exposure centre (local ns) of the triggers the frame cameras have answered."""
        self._centres_told = threading.Condition()
        self._last_told_mono_ns: int | None = None
        self.events_decoded = 0

    def align_window(self, offset_ns: int) -> None:
        """Centre the windows of the next reads ``offset_ns`` after their triggers (any thread)."""
        self._window_offset_ns = int(offset_ns)

    def centre_window(self, t_trigger_mono_ns: int, t_centre_mono_ns: int) -> None:
        """Centre the window of trigger ``t_trigger_mono_ns`` at ``t_centre_mono_ns`` (local ns):
        the exposure the frame cameras stamped for it (any thread; used while that read has not
        binned yet)."""
        with self._centres_told:
            self._centres[int(t_trigger_mono_ns)] = int(t_centre_mono_ns)
            while len(self._centres) > _CENTRES_KEPT:
                self._centres.popitem(last=False)
            self._last_told_mono_ns = time.monotonic_ns()
            self._centres_told.notify_all()

    def _centre_of(self, t_trigger_mono_ns: int, wait_until: float = 0.0) -> int | None:
        """The stamped centre of trigger ``t_trigger_mono_ns``, waiting for it until ``wait_until``
        (``time.monotonic()``; the default: no wait) while the frame cameras are answering; None
        when none comes."""
        with self._centres_told:
            while (centre := self._centres.get(int(t_trigger_mono_ns))) is None:
                last = self._last_told_mono_ns
                telling_s = -1.0 if last is None else TELLING_S - (time.monotonic_ns() - last) / 1e9
                wait_s = min(wait_until - time.monotonic(), telling_s)
                if wait_s <= 0:
                    return None
                self._centres_told.wait(wait_s)
            return centre

    def open(self) -> None:
        self.close()
        self._stream = self._opener()
        self._reader = Evt3Reader(
            self._stream,
            default_size_wh=(self._s.sensor_width_px, self._s.sensor_height_px),
            chunk_bytes=self._s.chunk_bytes,
        )
        self._buffer = EventBuffer()
        mode: str = self._s.clock
        if self._sensor_offset_ns is not None:
            mode = "external"
        elif mode == "auto":
            mode = "arrival" if self._reader.is_live else "replay"
        self._clock = SensorClock(mode, self._latency_ns)
        self._eof = False
        self._seq = 0

    @property
    def clock_mode(self) -> str:
        """``arrival`` or ``replay``: how sensor time is being mapped (decided at ``open``)."""
        return self._clock.mode

    def close(self) -> None:
        if self._stream is not None:
            with contextlib.suppress(OSError):
                self._stream.close()
        self._stream = None
        self._reader = None

    def _pull(self, timeout_s: float) -> bool:
        """Decode one more chunk into the buffer; False when nothing came (timeout or EOF)."""
        assert self._reader is not None
        try:
            batch = self._reader.read_batch(timeout_s)
        except EOFError:
            self._eof = True
            return False
        except (Evt3FormatError, OSError) as exc:
            raise CameraError(f"{self.name}: {exc}") from exc
        if batch is None:
            return False
        if len(batch):
            self._clock.observe_arrival(time.monotonic_ns(), int(batch.t_us[-1]))
            self._buffer.append(batch)
            self.events_decoded += len(batch)
        return True

    def read(self, t_trigger_mono_ns: int) -> RawFrame:
        if self._reader is None:
            raise CameraError(f"{self.name}: not open")
        deadline = time.monotonic() + self._s.read_timeout_ms / 1000.0
        while self._clock.offset_ns is None and self._buffer.newest_us is None and not self._eof:
            if not self._pull(max(0.0, deadline - time.monotonic())) and time.monotonic() >= deadline:
                break
        if self._sensor_offset_ns is not None and self._buffer.newest_us is not None:
            self._clock.offset_ns = self._sensor_offset_ns(self._buffer.newest_us)
        told = self._centre_of(t_trigger_mono_ns)
        t_centre_mono_ns = told if told is not None else t_trigger_mono_ns + self._window_offset_ns
        if self._clock.offset_ns is None and self._buffer.oldest_us is not None:
            self._clock.anchor_replay(self._buffer.oldest_us, t_centre_mono_ns - self._window_us * 500)
        window = self._window_at(t_centre_mono_ns)
        self._pull_until(window.end_us, deadline)
        # the frame cameras may have answered meanwhile, or may be about to
        exact = self._centre_of(t_trigger_mono_ns, min(deadline, time.monotonic() + CENTRE_WAIT_S))
        if exact is not None and exact != t_centre_mono_ns:
            t_centre_mono_ns, window = exact, self._window_at(exact)
            self._pull_until(window.end_us, deadline)
        if self._eof and (self._buffer.newest_us or -1) < window.start_us:
            raise CameraError(f"{self.name}: event stream ended")
        assert self._reader is not None
        width, height = self._reader.size_wh
        image = bin_polarity(self._buffer.window(window), (height, width), self._s.normalize_percentile)
        self._buffer.drop_before(window.start_us)
        frame = RawFrame(Modality.EVENT, t_centre_mono_ns, image, self._seq)
        self._seq += 1
        return frame

    def _window_at(self, t_centre_mono_ns: int) -> EventWindow:
        centre_us = self._clock.sensor_us(t_centre_mono_ns)
        if centre_us is None:
            raise CameraError(f"{self.name}: no events received within {self._s.read_timeout_ms} ms")
        return EventWindow.centred(centre_us, self._window_us)

    def _pull_until(self, end_us: int, deadline: float) -> None:
        """Decode until an event at or past ``end_us`` (the window is complete), EOF or ``deadline``."""
        while not self._eof and (self._buffer.newest_us or -1) < end_us:
            if not self._pull(max(0.0, deadline - time.monotonic())) and time.monotonic() >= deadline:
                break
