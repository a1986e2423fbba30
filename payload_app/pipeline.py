"""The payload's data flow in one place.

::

    frame sets (trigger -> 3 cameras -> assembly, pose interpolated at each frame's own time)
      -> detector (one worker thread)       -> Detections in the common image plane
      -> geolocation (camera model, pose)   -> GeoTargets on the ground
      -> tracker (ground-plane Kalman)      -> Tracks
      -> flight record (SQLite writer thread) and MAVLink reports (bandwidth budget)

:class:`Pipeline` only moves values between stages; each stage is a small Protocol below, built
and owned by :func:`payload_app.service.payload_service.build_service`. Degradation instead of
failure: with stale or missing telemetry, detections are recorded but not geolocated, tracked
or reported (counted as ``no_pose``); a frame set with a missing modality is detected on the
others (the detector masks it); a detector slower than the trigger makes the frame source drop
the oldest waiting frame sets (counted there), so latency stays bounded.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass
from typing import Protocol

from payload_app.stage_timing import stage_times
from payload_app.types import Detection, Footprint, FrameSet, GeoTarget, Track, VehicleState

log = logging.getLogger(__name__)


class Detector(Protocol):
    """The switched detector (:class:`payload_app.service.detection_switch.DetectionSwitch`)."""

    def detects(self, frame_set: FrameSet) -> bool:
        """Whether ``frame_set`` goes to the detector: detection runs now (the pilot's switch and the
        model's readiness) and the set was taken while it was switched on."""
        ...

    async def detect(self, frame_set: FrameSet) -> list[Detection]: ...


class Locator(Protocol):
    def locate_all(
        self, detections: Sequence[Detection], state: VehicleState
    ) -> tuple[Sequence[GeoTarget], Sequence[tuple[Detection, Exception]]]: ...

    def footprint(self, state: VehicleState, margin_px: float = 0.0) -> Footprint | None: ...


class GroundTracker(Protocol):
    def update(
        self, targets: Sequence[GeoTarget], t_boot_ms: float, footprint: Footprint | None = None
    ) -> list[Track]: ...

    @property
    def tracks(self) -> list[Track]: ...

    def reset(self) -> None: ...


class FlightRecord(Protocol):
    """The flight record (:class:`payload_app.report.store.SessionStore`)."""

    def record_frame_set(self, frame_set: FrameSet) -> None: ...

    def record_detections(
        self, items: Sequence[Detection | GeoTarget], *, frame_seq: int | None = None, t_boot_ms: float | None = None
    ) -> None: ...

    def record_tracks(self, tracks: Sequence[Track]) -> None: ...


class Reporter(Protocol):
    def on_frame_set(self, frame_set: FrameSet, *, file_url: str = "") -> int: ...

    def on_tracks(self, tracks: Sequence[Track], *, t_unix_s: float | None = None) -> None: ...


class StageBeat(Protocol):
    def beat(self, name: str, note: str = "") -> None: ...


@dataclass
class PipelineStats:
    """Counters since start; latencies in milliseconds (trigger -> tracks handed to the reporter)."""

    frame_sets: int = 0
    detected: int = 0
    detections: int = 0
    located: int = 0
    rejected: int = 0
    no_pose: int = 0
    last_tracks: int = 0
    last_latency_ms: float = float("nan")
    latencies_ms: list[float] | None = None
    stages_ms: list[dict[str, float]] | None = None
    """Per processed frame set, its stages (:func:`payload_app.stage_timing.stage_times`), last 2000."""

    def note_latency(self, ms: float, keep: int = 2000) -> None:
        self.last_latency_ms = ms
        if self.latencies_ms is None:
            self.latencies_ms = []
        self.latencies_ms.append(ms)
        del self.latencies_ms[:-keep]

    def note_stages(self, stages: dict[str, float], keep: int = 2000) -> None:
        if self.stages_ms is None:
            self.stages_ms = []
        self.stages_ms.append(stages)
        del self.stages_ms[:-keep]


def usable_pose(frame_set: FrameSet) -> VehicleState | None:
    """The frame set's interpolated pose when it is fit for geolocation (present, not stale)."""
    state = frame_set.state
    if state is None or state.stale or frame_set.t_boot_ms is None:
        return None
    return state


class Pipeline:
    """frame sets -> detector -> geolocation -> tracker -> record + reports (see module doc)."""

    def __init__(
        self,
        *,
        frames: AsyncIterator[FrameSet],
        detector: Detector,
        locator: Locator,
        tracker: GroundTracker,
        record: FlightRecord,
        reporter: Reporter,
        health: StageBeat,
    ) -> None:
        self.frames = frames
        self.detector = detector
        self.locator = locator
        self.tracker = tracker
        self.record = record
        self.reporter = reporter
        self.health = health
        self.stats = PipelineStats()
        self._tracking = False
        """True while the tracker holds tracks from detection that is still switched on."""
        self._tracks_t_unix_s: float | None = None
        """UTC time (s) of the frame set the tracker's states were last updated to."""

    async def run(self) -> None:
        """Process frame sets until the source ends or the task is cancelled."""
        async for frame_set in self.frames:
            self.record.record_frame_set(frame_set)
            self.reporter.on_frame_set(frame_set)
            self.stats.frame_sets += 1
            self.health.beat("frames")
            if self.detector.detects(frame_set):
                await self.process(frame_set)
            elif self._tracking:
                self.end_tracking()

    def end_tracking(self) -> None:
        """Detection went off: every live track is reported (and recorded) lost once, then forgotten.

        Without this the reporter would keep re-sending the last states as if still observed, and
        a later switch-on would coast tracks across the whole gap. The lost reports carry the time
        of the frame set those states belong to (the last one processed), not the moment of the
        switch-off: their positions are as of then.
        """
        ended = [dataclasses.replace(t, state="lost") for t in self.tracker.tracks
                 if t.state in ("confirmed", "coasting")]
        self.tracker.reset()
        self._tracking = False
        self.record.record_tracks(ended)
        self.reporter.on_tracks(ended, t_unix_s=self._tracks_t_unix_s)

    async def process(self, frame_set: FrameSet) -> list[Track]:
        """One frame set through detection, geolocation and tracking; returns the tracks."""
        self._tracking = True
        t_detect_ns = time.monotonic_ns()
        detections = await self.detector.detect(frame_set)
        t_detected_ns = time.monotonic_ns()
        self.health.beat("detector")
        self.stats.detected += 1
        self.stats.detections += len(detections)
        state = usable_pose(frame_set)
        if state is None or frame_set.t_boot_ms is None:
            self.stats.no_pose += 1
            self.record.record_detections(detections, frame_seq=frame_set.seq, t_boot_ms=frame_set.t_boot_ms)
            return []
        targets, rejected = self.locator.locate_all(detections, state)
        self.stats.located += len(targets)
        self.stats.rejected += len(rejected)
        self.record.record_detections([*targets, *(d for d, _ in rejected)], frame_seq=frame_set.seq,
                                        t_boot_ms=frame_set.t_boot_ms)
        tracks = self.tracker.update(targets, frame_set.t_boot_ms, self.locator.footprint(state))
        self._tracks_t_unix_s = frame_set.t_unix_s
        self.record.record_tracks(tracks)
        self.reporter.on_tracks(tracks, t_unix_s=frame_set.t_unix_s)
        self.stats.last_tracks = sum(t.state in ("confirmed", "coasting") for t in tracks)
        t_reported_ns = time.monotonic_ns()
        timing = frame_set.timing
        # from the trigger when the frame source says when it was (frame_set.t_mono_ns may be the exposure)
        self.stats.note_latency((t_reported_ns - (timing.t_trigger_mono_ns if timing else frame_set.t_mono_ns)) / 1e6)
        if timing is not None:
            self.stats.note_stages(stage_times(timing, t_detect_ns, t_detected_ns, t_reported_ns))
        return tracks
