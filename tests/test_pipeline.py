"""``Pipeline`` driven by small fakes of its Protocols: one stage at a time, no sockets, no model.

The end-to-end tests fly the real stages; these pin the data flow's own rules: degradation
without a pose, a lost modality, the detection switch, and what is counted.
"""

from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from payload_app.pipeline import Pipeline
from payload_app.types import Detection, Footprint, FrameSet, GeoTarget, Modality, Track, VehicleState
from tests.report.factories import make_frame_set, make_track


class Frames:
    """The frame source: yields the given frame sets, then ends."""

    def __init__(self, frame_sets: Sequence[FrameSet]) -> None:
        self._frame_sets = list(frame_sets)

    def __aiter__(self) -> AsyncIterator[FrameSet]:
        return self._gen()

    async def _gen(self) -> AsyncIterator[FrameSet]:
        for fs in self._frame_sets:
            yield fs


@dataclass
class FakeDetector:
    """Two boxes per frame set; records what it was given (its modality mask included)."""

    active: bool = True
    seen: list[FrameSet] = field(default_factory=list)

    def detects(self, frame_set: FrameSet) -> bool:
        return self.active

    async def detect(self, frame_set: FrameSet) -> list[Detection]:
        self.seen.append(frame_set)
        return [Detection((10.0, 10.0, 30.0, 20.0), 0.9, modalities=frame_set.modalities),
                Detection((50.0, 50.0, 70.0, 60.0), 0.2, modalities=frame_set.modalities)]


class NoFootprint:
    def contains(self, points_ne_m: np.ndarray) -> np.ndarray:
        return np.zeros(len(points_ne_m), bool)


@dataclass
class FakeLocator:
    """Locates boxes scoring >= 0.5; the others are rejected (e.g. above the horizon)."""

    calls: int = 0

    def locate_all(self, detections: Sequence[Detection], state: VehicleState
                   ) -> tuple[Sequence[GeoTarget], Sequence[tuple[Detection, Exception]]]:
        self.calls += 1
        located = [GeoTarget(d, state.t_boot_ms, state.lat_deg, state.lon_deg, 488.0, (1.0, 2.0, 0.0),
                             ((1.0, 0.0), (0.0, 1.0)), 1.0, 1.0, 50.0) for d in detections if d.score >= 0.5]
        rejected = [(d, ValueError("rejected")) for d in detections if d.score < 0.5]
        return located, rejected

    def footprint(self, state: VehicleState, margin_px: float = 0.0) -> Footprint | None:
        return NoFootprint()


@dataclass
class FakeTracker:
    updates: list[tuple[int, float]] = field(default_factory=list)
    resets: int = 0
    tracks: list[Track] = field(default_factory=list)

    def update(self, targets: Sequence[GeoTarget], t_boot_ms: float, footprint: Footprint | None = None
               ) -> list[Track]:
        assert footprint is not None
        self.updates.append((len(targets), t_boot_ms))
        self.tracks = [make_track(1, t_boot_ms=t_boot_ms), make_track(2, state="tentative", t_boot_ms=t_boot_ms)]
        return self.tracks

    def reset(self) -> None:
        self.resets += 1
        self.tracks = []


@dataclass
class FakeRecord:
    frame_sets: list[int] = field(default_factory=list)
    detections: list[tuple[int | None, list[Any]]] = field(default_factory=list)
    tracks: list[int] = field(default_factory=list)

    def record_frame_set(self, frame_set: FrameSet) -> None:
        self.frame_sets.append(frame_set.seq)

    def record_detections(self, items: Sequence[Detection | GeoTarget], *, frame_seq: int | None = None,
                          t_boot_ms: float | None = None) -> None:
        self.detections.append((frame_seq, list(items)))

    def record_tracks(self, tracks: Sequence[Track]) -> None:
        self.tracks.append(len(tracks))


@dataclass
class FakeReporter:
    frame_sets: int = 0
    reported: list[list[int]] = field(default_factory=list)
    states: list[list[tuple[int, str]]] = field(default_factory=list)
    times_unix_s: list[float | None] = field(default_factory=list)

    def on_frame_set(self, frame_set: FrameSet, *, file_url: str = "") -> int:
        self.frame_sets += 1
        return frame_set.seq

    def on_tracks(self, tracks: Sequence[Track], *, t_unix_s: float | None = None) -> None:
        self.reported.append([t.track_id for t in tracks])
        self.states.append([(t.track_id, t.state) for t in tracks if t.state != "tentative"])
        self.times_unix_s.append(t_unix_s)


@dataclass
class Beats:
    names: list[str] = field(default_factory=list)

    def beat(self, name: str, note: str = "") -> None:
        self.names.append(name)


@dataclass
class Rig:
    detector: FakeDetector = field(default_factory=FakeDetector)
    locator: FakeLocator = field(default_factory=FakeLocator)
    tracker: FakeTracker = field(default_factory=FakeTracker)
    record: FakeRecord = field(default_factory=FakeRecord)
    reporter: FakeReporter = field(default_factory=FakeReporter)
    health: Beats = field(default_factory=Beats)

    def run(self, frame_sets: Sequence[FrameSet]) -> Pipeline:
        pipeline = Pipeline(frames=Frames(frame_sets), detector=self.detector, locator=self.locator,
                            tracker=self.tracker, record=self.record, reporter=self.reporter, health=self.health)
        asyncio.run(pipeline.run())
        return pipeline


def test_a_frame_set_flows_through_every_stage_and_is_counted() -> None:
    rig = Rig()
    stats = rig.run([make_frame_set(0), make_frame_set(1)]).stats
    assert rig.record.frame_sets == [0, 1] and rig.reporter.frame_sets == 2
    assert stats.frame_sets == 2 and stats.detected == 2 and stats.detections == 4
    assert stats.located == 2 and stats.rejected == 2 and stats.no_pose == 0  # one of each per frame set
    # located and rejected detections are both in the flight record, tied to their frame set
    assert [(seq, len(items)) for seq, items in rig.record.detections] == [(0, 2), (1, 2)]
    assert rig.tracker.updates == [(1, 10_000.0), (1, 10_100.0)]
    assert rig.reporter.reported == [[1, 2], [1, 2]] and rig.record.tracks == [2, 2]
    assert stats.last_tracks == 1  # confirmed or coasting only
    assert stats.latencies_ms is not None and len(stats.latencies_ms) == 2
    assert rig.health.names.count("frames") == 2 and rig.health.names.count("detector") == 2


def test_without_a_pose_detections_are_recorded_but_not_located_tracked_or_reported() -> None:
    rig = Rig()
    stale = dataclasses.replace(make_frame_set(2), state=dataclasses.replace(make_frame_set(2).state, stale=True))
    unsynced = dataclasses.replace(make_frame_set(3), t_boot_ms=None)
    stats = rig.run([make_frame_set(1, with_pose=False), stale, unsynced]).stats
    assert stats.no_pose == 3 and stats.detected == 3 and stats.located == 0
    assert rig.locator.calls == 0 and rig.tracker.updates == [] and rig.reporter.reported == []
    assert [(seq, len(items)) for seq, items in rig.record.detections] == [(1, 2), (2, 2), (3, 2)]
    assert all(isinstance(d, Detection) for _, items in rig.record.detections for d in items)
    assert rig.reporter.frame_sets == 3  # frame sets still reach the camera protocol (image counters)


def test_a_frame_set_missing_a_modality_is_still_detected_tracked_and_reported() -> None:
    rig = Rig()
    thermal_lost = dataclasses.replace(make_frame_set(0), modalities=Modality.RGB | Modality.EVENT)
    stats = rig.run([thermal_lost]).stats
    assert rig.detector.seen[0].modalities == Modality.RGB | Modality.EVENT  # the detector masks it
    assert stats.located == 1 and rig.reporter.reported == [[1, 2]]
    located = [t for _, items in rig.record.detections for t in items if isinstance(t, GeoTarget)]
    assert located[0].detection.modalities == Modality.RGB | Modality.EVENT


def test_with_detection_switched_off_frame_sets_are_recorded_and_counted_only() -> None:
    rig = Rig(detector=FakeDetector(active=False))
    stats = rig.run([make_frame_set(k) for k in range(3)]).stats
    assert stats.frame_sets == 3 and stats.detected == 0 and rig.detector.seen == []
    assert rig.record.frame_sets == [0, 1, 2] and rig.record.detections == [] and rig.reporter.reported == []
    assert "detector" not in rig.health.names


@dataclass
class SwitchedDetector(FakeDetector):
    """Active for the first ``on_for`` frame sets asked about, then switched off."""

    on_for: int = 0

    def detects(self, frame_set: FrameSet) -> bool:
        self.on_for -= 1
        return self.on_for >= 0


def test_switching_detection_off_reports_live_tracks_lost_once_and_forgets_them() -> None:
    rig = Rig(detector=SwitchedDetector(on_for=2))
    rig.run([make_frame_set(k) for k in range(5)])
    assert len(rig.tracker.updates) == 2 and rig.tracker.resets == 1
    assert len(rig.reporter.states) == 3  # two frames tracked, one end of tracking, nothing after
    assert rig.reporter.states[-1] == [(1, "lost")]  # the confirmed track, not the tentative one
    assert rig.record.tracks[-1] == 1
    # the lost report is stamped with the last tracked frame's time (its state's), not left unstamped
    frames = [make_frame_set(k) for k in range(5)]
    assert rig.reporter.times_unix_s == [frames[0].t_unix_s, frames[1].t_unix_s, frames[1].t_unix_s]
    assert frames[1].t_unix_s is not None


def test_latencies_are_bounded_in_memory() -> None:
    rig = Rig()
    pipeline = Pipeline(frames=Frames([]), detector=rig.detector, locator=rig.locator, tracker=rig.tracker,
                        record=rig.record, reporter=rig.reporter, health=rig.health)
    for k in range(5000):
        pipeline.stats.note_latency(float(k))
    assert pipeline.stats.latencies_ms is not None and len(pipeline.stats.latencies_ms) == 2000
    assert pipeline.stats.last_latency_ms == 4999.0


@dataclass
class SlowDetector(FakeDetector):
    """Takes ``delay_s`` per call (an inference)."""

    delay_s: float = 0.03

    async def detect(self, frame_set: FrameSet) -> list[Detection]:
        await asyncio.sleep(self.delay_s)
        return await super().detect(frame_set)


def test_stages_of_a_frame_set_are_timed_from_its_trigger() -> None:
    import time

    from payload_app.types import FrameTiming

    now = time.monotonic_ns()
    ms = 1_000_000
    timing = FrameTiming(now - 100 * ms, {"rgb": now - 60 * ms, "thermal": now - 40 * ms}, now - 30 * ms, now - 20 * ms,
                         cameras=2)
    # the frame set is stamped at its exposure (10 ms after the trigger); latency counts from the trigger
    fs = dataclasses.replace(make_frame_set(0), t_mono_ns=now - 90 * ms, timing=timing)
    stats = Rig(detector=SlowDetector(delay_s=0.03)).run([fs, make_frame_set(1)]).stats
    assert stats.stages_ms is not None and len(stats.stages_ms) == 1  # the set without timing has none
    st = stats.stages_ms[0]
    assert st["capture"] == 60.0 and st["capture_rgb"] == 40.0 and st["waited"] == 10.0 and st["assemble"] == 10.0
    assert 30.0 <= st["detect"] < 1000.0 and st["total"] >= 130.0  # 100 ms before the run + the detector
    assert st["total"] == pytest.approx(sum(st[k] for k in ("capture", "waited", "timeout", "assemble", "handoff",
                                                              "detect", "post")), abs=1e-6)
    assert stats.latencies_ms is not None and stats.latencies_ms[0] == pytest.approx(st["total"], abs=1e-6)
