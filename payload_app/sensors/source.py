"""The frame source: trigger -> three capture threads -> assembly -> an async stream of FrameSets.

Usage::

    async with FrameSource(cameras, trigger, assembler, settings.capture) as source:
        async for frame_set in source:
            ...

For each trigger every camera is asked for its frame; the frame set is assembled as soon as
all have answered, or ``frame_timeout_ms`` after the trigger with what has arrived (the rest
is marked missing: a degraded frame set). Frame sets come out in trigger order. At most
``pending_sets`` are in collection (besides the one the consumer is already waiting for, unless
a newer one is complete); if the consumer falls behind, the oldest waiting one is dropped and
counted, so the newest wins.
Disconnected cameras are retried by their capture threads and reported in
:meth:`FrameSource.health`; the stream never stops because of a camera.

With a :class:`~payload_app.sensors.frame_recorder.FrameRecorder` every frame set is also queued for
recording (never blocking); the recorder is started and closed with the source.
:meth:`FrameSource.trigger_of` gives the trigger behind a recent frame set (``capture`` tells
whether a capture command asked for it).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import logging
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import TracebackType

from payload_app.aio import cancel_and_wait
from payload_app.sensors.assemble import Assembler
from payload_app.sensors.camera import Camera, RawFrame, WindowedCamera
from payload_app.sensors.capture import CameraHealth, CaptureThread
from payload_app.sensors.frame_recorder import FrameRecorder, FrameRecorderStatus
from payload_app.sensors.settings import CaptureSettings
from payload_app.sensors.trigger import Trigger, TriggerScheduler
from payload_app.types import FrameSet, FrameTiming, Modality, VehicleState

log = logging.getLogger(__name__)

_RECENT_TRIGGERS = 256
ALIGN_SETS = 15
"""Frame sets over which the frame cameras' exposure lag behind the trigger is a median
(``CaptureSettings.align_event_window``)."""
StateAt = Callable[[float], "VehicleState | None"]
"""``state_at(t_boot_ms)``: the interpolated vehicle state at an autopilot time (telemetry)."""


@dataclass(frozen=True)
class SourceHealth:
    """Counters of the frame source and a health snapshot of each camera."""

    cameras: tuple[CameraHealth, ...]
    sets: int
    degraded_sets: int
    dropped_sets: int
    triggers_missed: int
    boot_clock_jumps: int
    assembly_errors: dict[str, str] = field(default_factory=dict)
    recorder: FrameRecorderStatus | None = None
    no_state_sets: int = 0
    """Frame sets for which ``state_at`` had no vehicle state (telemetry unavailable)."""

    @property
    def all_connected(self) -> bool:
        return all(c.connected for c in self.cameras)

    @property
    def unusable(self) -> list[str]:
        """Names of the cameras detection goes without now: disconnected, or delivering frames
        the assembler leaves out (``assembly_errors``: a washed-out thermal image, a wrong size)."""
        return [c.name for c in self.cameras if not c.connected or c.modality.names()[0] in self.assembly_errors]


@dataclass(eq=False)
class _Pending:
    trigger: Trigger
    expected: int
    frames: dict[Modality, RawFrame] = field(default_factory=dict)
    arrived_ns: dict[str, int] = field(default_factory=dict)
    """When each camera's frame reached the source (capture thread's clock), by modality name."""
    answered: int = 0
    dropped: bool = False
    done: asyncio.Event = field(default_factory=asyncio.Event)


class FrameSource:
    """Async iterator of assembled :class:`~payload_app.types.FrameSet` (see module doc)."""

    def __init__(
        self,
        cameras: Sequence[Camera],
        trigger: TriggerScheduler,
        assembler: Assembler,
        settings: CaptureSettings,
        *,
        state_at: StateAt | None = None,
        recorder: FrameRecorder | None = None,
    ) -> None:
        modalities = [c.modality for c in cameras]
        if len(set(modalities)) != len(modalities):
            raise ValueError(f"one camera per modality; got {[m.names()[0] for m in modalities]}")
        self._cameras = list(cameras)
        self._windowed = [c for c in self._cameras if isinstance(c, WindowedCamera)]
        """The cameras that place their own window (event), told where the exposures fall."""
        self.trigger = trigger
        self._assembler = assembler
        self._s = settings
        self._state_at = state_at
        self._recorder = recorder
        self._recent: collections.OrderedDict[int, Trigger] = collections.OrderedDict()
        self._threads: list[CaptureThread] = []
        self._pending: collections.deque[_Pending] = collections.deque()
        self._awaited: _Pending | None = None
        self._by_seq: dict[int, _Pending] = {}
        self._ready = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._sets = self._degraded = self._dropped = self._no_state = 0
        self._last_state_error = ""
        self._failure: Exception | None = None
        self._exposure_lags_ns: collections.deque[int] = collections.deque(maxlen=ALIGN_SETS)

    # -- lifecycle ----------------------------------------------------------------------------
    async def __aenter__(self) -> FrameSource:
        self._loop = asyncio.get_running_loop()
        if self._recorder is not None:
            self._recorder.start()
        self._threads = [CaptureThread(c, self._deliver_threadsafe, self._s) for c in self._cameras]
        for t in self._threads:
            t.start()
        self._task = asyncio.create_task(self._trigger_loop(), name="frame-source-trigger")
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await cancel_and_wait(self._task)
        await asyncio.gather(*(asyncio.to_thread(t.stop) for t in self._threads))
        if self._recorder is not None:
            await asyncio.to_thread(self._recorder.close)

    # -- producer -----------------------------------------------------------------------------
    async def _trigger_loop(self) -> None:
        try:
            await self._produce()
        except Exception as exc:  # a bug or a dead clock: end the stream with the cause
            log.exception("frame source trigger loop failed")
            self._failure = exc
        finally:
            self._ready.set()  # wake a waiting consumer, which then sees the loop has ended

    async def _produce(self) -> None:
        while True:
            trig = await self.trigger.next()
            pending = _Pending(trig, expected=len(self._threads))
            if pending.expected == 0:
                pending.done.set()
            self._pending.append(pending)
            self._by_seq[trig.seq] = pending
            self._recent[trig.seq] = trig
            while len(self._recent) > _RECENT_TRIGGERS:
                self._recent.popitem(last=False)
            while len(self._pending) > self._s.pending_sets:
                # newest wins, but the set the consumer is already waiting for goes only when a newer
                # one is complete: with cameras slower than the trigger period, dropping it would
                # starve the consumer of every set
                victim = next((p for p in self._pending if p is not self._awaited or self._newer_done(p)), None)
                if victim is None or victim is pending:
                    break
                self._pending.remove(victim)
                self._by_seq.pop(victim.trigger.seq, None)
                victim.dropped = True
                self._dropped += 1
            for t in self._threads:
                t.request(trig.seq, trig.t_mono_ns)
            self._ready.set()

    def _newer_done(self, pending: _Pending) -> bool:
        """True when a set triggered after ``pending`` is already complete."""
        later = False
        for p in self._pending:
            if later and p.done.is_set():
                return True
            later = later or p is pending
        return False

    def _deliver_threadsafe(self, seq: int, modality: Modality, frame: RawFrame | None) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # loop closing during shutdown
                loop.call_soon_threadsafe(self._deliver, seq, modality, frame, time.monotonic_ns())

    def _deliver(self, seq: int, modality: Modality, frame: RawFrame | None, t_arrived_ns: int | None = None) -> None:
        pending = self._by_seq.get(seq)
        if pending is None:
            if frame is not None:
                for t in self._threads:
                    if t.camera.modality == modality:
                        t.count_late()
            return
        if frame is not None:
            pending.frames[modality] = frame
            pending.arrived_ns[modality.names()[0]] = t_arrived_ns or time.monotonic_ns()
            if modality in (Modality.RGB, Modality.THERMAL):
                self._centre_event_windows(pending)
        pending.answered += 1
        if pending.answered >= pending.expected:
            pending.done.set()

    # -- consumer -----------------------------------------------------------------------------
    def __aiter__(self) -> FrameSource:
        return self

    async def __anext__(self) -> FrameSet:
        if self._task is None:
            raise RuntimeError("FrameSource must be entered (async with) before iterating")
        while True:
            while not self._pending:
                if self._task.done():
                    raise RuntimeError(f"frame source trigger loop ended: {self._failure!r}") from self._failure
                self._ready.clear()
                await self._ready.wait()
            pending = self._pending[0]
            deadline_ns = pending.trigger.t_mono_ns + round(self._s.frame_timeout_ms * 1e6)
            timeout_s = max(0.0, (deadline_ns - self.trigger.now_ns()) / 1e9)
            self._awaited = pending
            try:
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(pending.done.wait(), timeout_s)
            finally:
                self._awaited = None
            if pending.dropped:
                continue  # the producer gave up on it while we waited: take the next one
            self._pending.popleft()
            self._by_seq.pop(pending.trigger.seq, None)
            return await asyncio.to_thread(self._assemble, pending, time.monotonic_ns())

    def _frame_time(self, pending: _Pending) -> Trigger:
        """The trigger, re-stamped at the cameras' mean exposure time when ``frame_time = "exposure"``
        (all three time stamps: local, autopilot and UTC; ``seq`` still names the trigger)."""
        trig = pending.trigger
        if self._s.frame_time != "exposure":
            return trig
        times = [f.t_mono_ns for m, f in pending.frames.items() if m in (Modality.RGB, Modality.THERMAL)]
        if not times:
            return trig
        t_mono_ns = round(sum(times) / len(times))
        mapper = self.trigger.stamper.mapper
        t_boot_ms = mapper.boot_ms_from_mono_ns(t_mono_ns) if mapper is not None else None
        t_unix_s = trig.t_unix_s + (t_mono_ns - trig.t_mono_ns) / 1e9
        return dataclasses.replace(trig, t_mono_ns=t_mono_ns, t_boot_ms=t_boot_ms, t_unix_s=t_unix_s)

    def _state(self, trig: Trigger) -> VehicleState | None:
        if self._state_at is None or trig.t_boot_ms is None:
            return None
        try:
            return self._state_at(trig.t_boot_ms)
        except Exception as exc:  # telemetry trouble (TelemetryUnavailable, ...) must not stop the frames
            self._no_state += 1
            if str(exc) != self._last_state_error:
                self._last_state_error = str(exc)
                log.warning("no vehicle state at t_boot_ms %.1f: %s", trig.t_boot_ms, exc)
            return None

    def _frame_exposure_ns(self, pending: _Pending) -> int | None:
        """Mean exposure stamp (local ns) of the trigger's RGB and thermal frames so far; None when
        none has come, or when no windowed camera (event) is to be told."""
        times = [f.t_mono_ns for m, f in pending.frames.items() if m in (Modality.RGB, Modality.THERMAL)]
        if not times or not self._windowed or not self._s.align_event_window:
            return None
        return round(sum(times) / len(times))

    def _centre_event_windows(self, pending: _Pending) -> None:
        """Tell the windowed cameras (event) this trigger's exposure as the frame cameras stamped it
        so far, for a window not yet cut."""
        t_exposure_ns = self._frame_exposure_ns(pending)
        if t_exposure_ns is None:
            return
        for camera in self._windowed:
            camera.centre_window(pending.trigger.t_mono_ns, t_exposure_ns)

    def _align_event_windows(self, pending: _Pending) -> None:
        """Tell the windowed cameras (event) the frame cameras' median exposure lag behind the trigger."""
        t_exposure_ns = self._frame_exposure_ns(pending)
        if t_exposure_ns is None:
            return
        self._exposure_lags_ns.append(t_exposure_ns - pending.trigger.t_mono_ns)
        lag_ns = int(statistics.median(self._exposure_lags_ns))
        for camera in self._windowed:
            camera.align_window(lag_ns)

    def _assemble(self, pending: _Pending, t_taken_ns: int) -> FrameSet:
        self._align_event_windows(pending)
        trig = self._frame_time(pending)
        state = self._state(trig)
        fs = self._assembler.assemble(
            pending.frames,
            seq=trig.seq,
            t_mono_ns=trig.t_mono_ns,
            t_boot_ms=trig.t_boot_ms,
            t_unix_s=trig.t_unix_s,
            state=state,
        )
        timing = FrameTiming(pending.trigger.t_mono_ns, dict(pending.arrived_ns), t_taken_ns, time.monotonic_ns(),
                             pending.expected)
        fs = dataclasses.replace(fs, timing=timing)
        self._sets += 1
        if fs.degraded:
            self._degraded += 1
        if self._recorder is not None:
            self._recorder.submit(fs)
        return fs

    def trigger_of(self, seq: int) -> Trigger | None:
        """The trigger of one of the last frame sets (by ``FrameSet.seq``), None if too old."""
        return self._recent.get(seq)

    def health(self) -> SourceHealth:
        errors = {m.names()[0]: e for m, e in self._assembler.last_error.items() if e}
        return SourceHealth(
            tuple(t.health() for t in self._threads),
            self._sets,
            self._degraded,
            self._dropped,
            self.trigger.stats.missed,
            self.trigger.stamper.boot_jumps,
            errors,
            self._recorder.status if self._recorder is not None else None,
            self._no_state,
        )
