"""Post-flight reprocessing: a flight record's detections through geolocation, tracking and reporting again.

``payload-app reprocess --record SESSION_DIR --out DIR [--boresight FILE] [--config PROFILE]``

A boresight calibration (``payload-app calibrate boresight``) estimated after landing, from the same
flight's record, also absorbs that flight's autopilot attitude biases, which a calibration carried
over from another flight cannot. Applying it afterwards is the survey workflow: the live reports
were the best the aircraft knew, the reprocessed ones are the deliverable.

What runs is the production :class:`~payload_app.pipeline.Pipeline` itself, fed from the record:

* frame sets: every ``frame_sets`` row in capture order, with its recorded pose (no pixels: the
  detector is not run again);
* detector: the row's recorded detections (``detections`` table), on exactly the frame sets the
  flight processed. Those are the frame sets between the first and last one with a recorded
  detection or track inside each interval the record's ``mission_events`` say detection was on
  (:mod:`payload_app.report.mission_log`; no switch recorded: the whole record). Leaving an interval
  reports every live track lost once, as in flight;
* geolocation and tracker: built from the ``[geo]`` and ``[tracker]`` settings the record was
  flown with (its manifest), or from ``--config``; ``--boresight`` replaces the four calibrated
  values (:func:`payload_app.geo.boresight_data.read_boresight_file`);
* reports: the production :class:`~payload_app.report.sink.ReportSink` with the record's
  ``[report]`` budget and rates, its clock set to each frame set's recorded monotonic time and
  ticked at 20 Hz between them, so the same scheduling and bandwidth decisions are made. Every
  message is packed with pymavlink and decoded as the ground tool decodes it.

Output: ``DIR/reports.geojson`` (the ground tool's form, :func:`~payload_app.report.received.reports_geojson`,
which ``eval-track`` scores) and ``DIR/reprocess.json`` (what was used and counted).

Limits: the record keeps the pose (and, from flight-record schema 3 on, the body rates with which
geolocation widens its timing uncertainty in turns), not the telemetry behind it, so terrain must
come from a DEM or a flat plane (a TERRAIN_REPORT or range-to-ground the flight used is not
recorded); gimbal attitudes are not recorded either (a fixed mount is assumed). The tracker's
associations are recomputed, so they may differ from the flight's where a calibration moves a
detection across a gate, and, in records before schema 3, where the missing rates made a target's
uncertainty smaller than in flight (a few millimetres to centimetres of h_acc, enough to flip an
association at the gate's edge and give a track id to another vehicle from then on).
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from payload_app.geo.settings import GeoSettings
from payload_app.mavlink.parser import PacketParser
from payload_app.report.mission_log import detection_intervals, detection_switches
from payload_app.report.received import ReceivedReport, decode_report, reports_geojson
from payload_app.report.record_schema import detection_from_row, pose_from_row
from payload_app.report.settings import ReportSettings
from payload_app.report.store import DB_NAME, MANIFEST_NAME, flown_config, read_rows
from payload_app.track.settings import TrackerSettings
from payload_app.types import Detection, FrameSet, GeoTarget, Modality, Track

log = logging.getLogger(__name__)

TICK_S = 0.05
"""The report sink's timer period in flight (its ``tick_hz`` 20)."""
FLUSH_S = 2.0
"""Sink ticks after the last frame set, so that what the budget held back still goes out."""
SWITCH_TOLERANCE_S = 1.0
"""A frame set counts as inside a detection interval this far beyond its ends (the switch is
stamped when received, the frame set when exposed)."""
PROGRESS_EVERY = 2000
"""A progress line every 10 % of the frame sets, and not more often than this many."""
_NO_PIXELS = np.zeros((0, 0, 5), dtype=np.uint8)


class ReprocessError(ValueError):
    """A record that cannot be reprocessed (the message names the file and what is wrong)."""


@dataclass(frozen=True)
class RecordedFrame:
    """One recorded frame set (pose only), whether the flight ran detection on it, and its detections."""

    frame_set: FrameSet
    processed: bool
    detections: tuple[Detection, ...] = ()


@dataclass
class _ReplayClock:
    """The replay's monotonic time (s) and its UTC equivalent."""

    mono_s: float = 0.0
    unix_minus_mono_s: float = 0.0

    def __call__(self) -> float:
        return self.mono_s

    @property
    def unix_s(self) -> float:
        return self.mono_s + self.unix_minus_mono_s


def load_recorded_frames(session_dir: Path) -> list[RecordedFrame]:
    """Every frame set of the record in capture order, with the detections the flight ran on it
    (see the module doc for which frame sets count as processed)."""
    db_path = Path(session_dir) / DB_NAME
    try:
        frame_rows = sorted(read_rows(session_dir, "frame_sets"), key=lambda r: (r["t_mono_ns"], r["seq"]))
        detection_rows = read_rows(session_dir, "detections")
        track_times = {round(float(r["t_boot_ms"]), 3) for r in read_rows(session_dir, "tracks")}
        intervals = detection_intervals(detection_switches(db_path))
    except FileNotFoundError as exc:
        raise ReprocessError(str(exc)) from None
    except Exception as exc:  # sqlite3.Error, a missing column: not a flight record we can read
        raise ReprocessError(f"{db_path}: not a readable flight record: {exc}") from None
    if not frame_rows:
        raise ReprocessError(f"{db_path}: no frame sets recorded")
    by_seq: dict[int, list[Detection]] = {}
    for r in detection_rows:
        if r["frame_seq"] is not None:
            by_seq.setdefault(int(r["frame_seq"]), []).append(detection_from_row(r))

    def evidence(r: Any) -> bool:
        t = r["t_boot_ms"]
        return int(r["seq"]) in by_seq or (t is not None and round(float(t), 3) in track_times)

    def interval_of(r: Any) -> int | None:
        if not intervals:
            return 0
        t = r["t_unix_s"]
        if t is None:
            return None
        for k, iv in enumerate(intervals):
            off = float("inf") if iv.off_unix_s is None else iv.off_unix_s
            if iv.on_unix_s - SWITCH_TOLERANCE_S <= float(t) <= off + SWITCH_TOLERANCE_S:
                return k
        return None

    spans: dict[int, tuple[int, int]] = {}
    for i, r in enumerate(frame_rows):
        k = interval_of(r)
        if k is not None and evidence(r):
            first, _ = spans.get(k, (i, i))
            spans[k] = (first, i)
    processed = np.zeros(len(frame_rows), dtype=bool)
    for first, last in spans.values():
        processed[first:last + 1] = True
    frames = []
    for i, r in enumerate(frame_rows):
        fs = FrameSet(seq=int(r["seq"]), t_mono_ns=int(r["t_mono_ns"]), image=_NO_PIXELS,
                      modalities=Modality(int(r["modalities"])),
                      t_boot_ms=None if r["t_boot_ms"] is None else float(r["t_boot_ms"]),
                      t_unix_s=None if r["t_unix_s"] is None else float(r["t_unix_s"]), state=pose_from_row(r))
        frames.append(RecordedFrame(fs, bool(processed[i]), tuple(by_seq.get(fs.seq, ()))))
    outside = sum(len(f.detections) for f in frames if not f.processed)
    if outside:
        log.warning("%s: %d recorded detections lie outside the detection-on intervals of its mission events; "
                    "they are not reprocessed", db_path, outside)
    return frames


class RecordReplay:
    """The recorded frame sets as the pipeline's frame source and, for the same frame sets, its
    detector (the recorded detections). ``tick`` is called every :data:`TICK_S` of recorded time
    between frame sets (the report sink's timer)."""

    def __init__(self, frames: Sequence[RecordedFrame], clock: _ReplayClock, tick: Callable[[], None]) -> None:
        self._frames = frames
        self._clock = clock
        self._tick = tick
        self._current: RecordedFrame | None = None

    async def __aiter__(self) -> AsyncIterator[FrameSet]:
        step = max(len(self._frames) // 10, PROGRESS_EVERY)
        for i, frame in enumerate(self._frames):
            if i and i % step == 0:
                log.info("reprocess: %d of %d frame sets (%.0f %%)", i, len(self._frames), 100 * i / len(self._frames))
            t_s = frame.frame_set.t_mono_ns / 1e9
            if frame.frame_set.t_unix_s is not None:
                self._clock.unix_minus_mono_s = frame.frame_set.t_unix_s - t_s
            if self._current is None:
                self._clock.mono_s = t_s
            while self._clock.mono_s + TICK_S < t_s:
                self._clock.mono_s += TICK_S
                self._tick()
            self._clock.mono_s = max(self._clock.mono_s, t_s)
            self._current = frame
            yield frame.frame_set
        for _ in range(round(FLUSH_S / TICK_S)):
            self._clock.mono_s += TICK_S
            self._tick()

    def detects(self, frame_set: FrameSet) -> bool:
        return self._current is not None and self._current.frame_set is frame_set and self._current.processed

    async def detect(self, frame_set: FrameSet) -> list[Detection]:
        assert self._current is not None and self._current.frame_set is frame_set
        return list(self._current.detections)


class LoopbackLink:
    """A ``MessageLink`` whose sent messages are packed with pymavlink (as ``system_id`` and the
    sending component) and decoded at once as the ground tool decodes them, into :attr:`reports`."""

    def __init__(self, dialect: ModuleType, clock: _ReplayClock, *, system_id: int = 1,
                 supervisor_component_id: int = 191) -> None:
        self._d = dialect
        self._clock = clock
        self._system_id = system_id
        self._supervisor = supervisor_component_id
        self._encoders: dict[int, Any] = {}
        self._parser = PacketParser(dialect)
        self.reports: list[ReceivedReport] = []
        self.sent: dict[str, int] = {}

    @property
    def system_id(self) -> int:
        return self._system_id

    @property
    def supervisor_component_id(self) -> int:
        return self._supervisor

    def subscribe(self, msg_type: str, callback: Any, *, component: int | None = None) -> Callable[[], None]:
        return lambda: None  # nothing is received in a replay

    def send(self, msg: Any, *, component_id: int | None = None) -> bool:
        comp = self._supervisor if component_id is None else component_id
        encoder = self._encoders.get(comp)
        if encoder is None:
            encoder = self._encoders[comp] = self._d.MAVLink(None, self._system_id, comp)
        for decoded in self._parser.feed(msg.pack(encoder)):
            name = decoded.get_type()
            self.sent[name] = self.sent.get(name, 0) + 1
            report = decode_report(decoded, t_rx_unix_s=self._clock.unix_s)
            if report is not None:
                self.reports.append(report)
        self._parser.end_datagram()
        return True


class _NoRecord:
    """The pipeline's flight record in a replay: the input is the record, nothing is written."""

    def record_frame_set(self, frame_set: FrameSet) -> None:
        """Nothing to write: this frame set came from the record."""

    def record_detections(self, items: Sequence[Detection | GeoTarget], *, frame_seq: int | None = None,
                          t_boot_ms: float | None = None) -> None:
        """Nothing to write (the reprocessed reports are the output)."""

    def record_tracks(self, tracks: Sequence[Track]) -> None:
        """Nothing to write (the reprocessed reports are the output)."""


class _NoHealth:
    """No watchdog in a replay."""

    def beat(self, name: str, note: str = "") -> None:
        """A replay has no stage that could stall unseen."""


@dataclass(frozen=True)
class ReprocessSettings:
    """The sections a reprocessing uses, and where they came from."""

    geo: GeoSettings
    tracker: TrackerSettings
    report: ReportSettings
    supervisor_component_id: int
    signed: bool
    """The flight signed its messages (13 more bytes each against the report budget)."""
    source: str
    """"record manifest" or the profile's path."""


@dataclass
class ReprocessResult:
    """The reports received from the replayed report path, and what the pipeline counted."""

    reports: list[ReceivedReport]
    frame_sets: int
    processed: int
    detections: int
    located: int
    rejected: int
    messages: dict[str, int] = field(default_factory=dict)

    def report_states(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for r in self.reports:
            if r.msg_type == "PAYLOAD_TRACK_REPORT":
                out[r.state] = out.get(r.state, 0) + 1
        return out


def record_settings(session_dir: Path, profile: Path | None = None) -> ReprocessSettings:
    """The ``[geo]``, ``[tracker]``, ``[report]`` and ``[link]`` settings of the record's manifest
    (the flight's own), or of ``profile`` when given (:class:`ReprocessError` when neither loads)."""
    from pydantic import ValidationError

    from payload_app.geo.boresight_data import BoresightError, record_geo_settings
    from payload_app.mavlink.settings import LinkSettings

    if profile is not None:
        from payload_app.config import ConfigError, load_config

        try:
            cfg = load_config(profile)
        except ConfigError as exc:
            raise ReprocessError("; ".join(exc.problems)) from None
        return ReprocessSettings(cfg.geo, cfg.tracker, cfg.report, cfg.link.supervisor_component_id,
                                 cfg.link.signing_key_file is not None, str(profile))
    path = Path(session_dir) / MANIFEST_NAME
    config = flown_config(session_dir) or {}
    if not all(isinstance(config.get(k), dict) for k in ("geo", "tracker", "report", "link")):
        raise ReprocessError(f"{path}: no flown [geo]/[tracker]/[report]/[link] settings; give the profile "
                             "with --config")
    try:
        geo = record_geo_settings(session_dir)
        assert geo is not None  # checked above
        link = LinkSettings(**config["link"])
        return ReprocessSettings(geo, TrackerSettings(**config["tracker"]), ReportSettings(**config["report"]),
                                 link.supervisor_component_id, link.signing_key_file is not None, "record manifest")
    except BoresightError as exc:
        raise ReprocessError(str(exc)) from None
    except (ValidationError, ValueError, TypeError) as exc:
        raise ReprocessError(f"{path}: the settings it was flown with do not load here ({exc}); give the profile "
                             "with --config") from None


async def reprocess(frames: Sequence[RecordedFrame], settings: ReprocessSettings) -> ReprocessResult:
    """Run the recorded frame sets through the production pipeline (see the module doc)."""
    from payload_app.geo.geolocate import Geolocator
    from payload_app.mavlink.dialect import load_dialect
    from payload_app.pipeline import Pipeline
    from payload_app.report.sink import ReportSink
    from payload_app.track.tracker import Tracker

    dialect = load_dialect("payload_app")
    clock = _ReplayClock()
    link = LoopbackLink(dialect, clock, supervisor_component_id=settings.supervisor_component_id)
    locator = Geolocator(settings.geo)
    camera = locator.camera.intrinsics
    sink = ReportSink(settings.report, link, dialect, signed=settings.signed, clock=clock,
                      fov_deg=(camera.hfov_deg, camera.vfov_deg))
    replay = RecordReplay(frames, clock, sink.pump)
    pipeline = Pipeline(frames=replay.__aiter__(), detector=replay, locator=locator,
                        tracker=Tracker(settings.tracker), record=_NoRecord(), reporter=sink, health=_NoHealth())
    await pipeline.run()
    stats = pipeline.stats
    return ReprocessResult(link.reports, stats.frame_sets, stats.detected, stats.detections, stats.located,
                           stats.rejected, dict(link.sent))


def reprocess_record(session_dir: Path, out_dir: Path, *, boresight_file: Path | None = None,
                     profile: Path | None = None) -> dict[str, Any]:
    """Reprocess ``session_dir`` into ``out_dir`` (``reports.geojson``, ``reprocess.json``); returns the summary."""
    from payload_app.geo.boresight_data import PARAM_NAMES, read_boresight_file

    if not Path(session_dir).is_dir():
        raise ReprocessError(f"{session_dir}: no such session directory (give STATE_DIR/sessions/<session>)")
    settings = record_settings(session_dir, profile)
    flown = {name: getattr(settings.geo, name) for name in PARAM_NAMES}
    if boresight_file is not None:
        try:
            values = read_boresight_file(boresight_file)
            geo = GeoSettings(**{**settings.geo.model_dump(), **values, "boresight_file": None})
        except ValueError as exc:
            raise ReprocessError(str(exc)) from None
        settings = dataclasses.replace(settings, geo=geo)
    frames = load_recorded_frames(session_dir)
    result = asyncio.run(reprocess(frames, settings))
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "reports.geojson").write_text(json.dumps(reports_geojson(result.reports), indent=1) + "\n",
                                             encoding="utf-8")
    summary = {
        "record": str(session_dir), "settings": settings.source,
        "boresight_file": None if boresight_file is None else str(boresight_file),
        "flown": flown, "applied": {name: getattr(settings.geo, name) for name in PARAM_NAMES},
        "frame_sets": result.frame_sets, "processed": result.processed, "detections": result.detections,
        "located": result.located, "rejected": result.rejected, "track_reports": result.report_states(),
        "messages": result.messages, "reports_geojson": str(out_dir / "reports.geojson"),
    }
    (out_dir / "reprocess.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    return summary
