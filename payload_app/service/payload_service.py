"""The composition root: build every stage from the config and own their lifecycle.

:func:`build_service` only records the config and the stages given to it: building reads no
file and opens nothing. :meth:`PayloadService.prepare` (entering calls it first) reads the
profile's input files (MAVLink dialect, signing key, camera calibration, persisted parameters,
terrain) and builds every stage; a missing or corrupt file raises :class:`ServiceInputError`
naming it, before anything is opened. Entering the returned :class:`PayloadService` then opens
the resources in data-flow order on one :class:`contextlib.AsyncExitStack` (flight record,
MAVLink link, time sync, mission control, reports, frame source) and closes them in reverse.
The model loads in a worker thread after the link is up, so the payload's components
heartbeat within seconds of start while commands get IN_PROGRESS / TEMPORARILY_REJECTED.
READY=1 goes to systemd once the model has loaded and run once; WATCHDOG=1 only while every
stage makes progress (:class:`HealthMonitor`).

Signals: SIGTERM/SIGINT stop gracefully (stop triggers, drain the pipeline, flush the store,
final STATUSTEXT) within ``service.stop_timeout_s``; SIGHUP re-reads the profile, applies what
is safe to change live and logs what needs a restart (RELOADING=1 ... READY=1 to systemd).

Failures are never swallowed: the pipeline, the housekeeping and every background task the
stages started (link, time sync, control, reports, frame source) are supervised; one that
ends with an exception, or an exception the event loop reports (a transport callback), is
logged with its traceback and stops the service with :class:`ServiceFailure`, so
``payload-app run`` exits 1 and systemd restarts it instead of leaving a zombie for the watchdog.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import gc
import json
import logging
import math
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

from payload_app import __version__
from payload_app.companion.status import LINK_TYPE_UART, LINK_TYPE_WIRED, CompanionReporter
from payload_app.config import ConfigError, PayloadConfig, load_config
from payload_app.control.parameters import (
    PARAM_CONFIRM_HITS,
    PARAM_MIN_CONFIDENCE,
    ParameterTable,
    payload_parameters,
)
from payload_app.control.server import ControlServer
from payload_app.control.statustext import SEVERITY_WARNING
from payload_app.detect.runtime import DetectorRuntime
from payload_app.geo.geolocate import Geolocator
from payload_app.mavlink.dialect import DialectError, load_dialect
from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings
from payload_app.mavlink.signing_clock import TIMESTAMP_FILE_NAME
from payload_app.mavlink.telemetry import TelemetryHistory, TelemetryUnavailable
from payload_app.mavlink.timesync import TimeSync
from payload_app.pipeline import Pipeline
from payload_app.report.sink import ReportSink
from payload_app.report.store import SessionStore
from payload_app.sensors.build import build_frame_source
from payload_app.sensors.camera import Camera
from payload_app.sensors.source import FrameSource
from payload_app.service.detection_switch import DetectionSwitch
from payload_app.service.health import HealthMonitor
from payload_app.service.inflight_boresight import InFlightBoresight
from payload_app.service.mission_control import MissionControl, build_mission_control
from payload_app.service.reload import apply_reload, reloaded_config
from payload_app.service.sdnotify import SystemdNotifier, await_extending_start, watchdog_interval_s
from payload_app.stage_timing import GcPauses, freeze_startup_objects, summarize_stages, thread_cpu_s
from payload_app.track.tracker import Tracker
from payload_app.types import VehicleState

log = logging.getLogger(__name__)


STAGE_MAX_SILENCE_S = {"frames": 10.0, "detector": 60.0, "loop": 5.0}
"""A stage silent for longer than this (while not paused) stops the watchdog."""

EXIT_FAILURE = 1
"""Exit status of a service that stopped on a failure (systemd's Restart=on-failure restarts it)."""


class ServiceFailure(RuntimeError):
    """A supervised task or the event loop failed; the service stopped (message: what and why)."""


class ServiceInputError(ValueError):
    """An input file of the profile (dialect, signing key, calibration, parameters, terrain) is
    missing or corrupt: the service cannot be built. The message names the file and the problem."""


@dataclasses.dataclass(frozen=True)
class _GivenStages:
    """Stages passed to :func:`build_service` instead of being built from the config."""

    cameras: Sequence[Camera] | None = None
    frames: FrameSource | None = None
    detector: DetectionSwitch | None = None
    locator: Geolocator | None = None
    tracker: Tracker | None = None
    store: SessionStore | None = None


class PayloadService:
    """Every stage of the payload, built from one config (see the module doc).

    The stage attributes (``link``, ``frames``, ``detector``, ``pipeline``, ``params``, ...) exist
    once :meth:`prepare` has run (entering the service runs it).
    """

    dialect: ModuleType
    link: MavlinkLink
    timesync: TimeSync
    telemetry: TelemetryHistory
    frames: FrameSource
    detector: DetectionSwitch
    locator: Geolocator
    tracker: Tracker
    store: SessionStore
    mirror_link: MavlinkLink | None
    mission: MissionControl
    control: ControlServer
    reporter: ReportSink
    params: ParameterTable
    pipeline: Pipeline
    companion: CompanionReporter

    def __init__(self, cfg: PayloadConfig, *, cameras: Sequence[Camera] | None = None,
                 config_path: Path | None = None, frames: FrameSource | None = None,
                 detector: DetectionSwitch | None = None, locator: Geolocator | None = None,
                 tracker: Tracker | None = None, store: SessionStore | None = None) -> None:
        self.cfg = cfg
        self.config_path = config_path
        self._given = _GivenStages(cameras, frames, detector, locator, tracker, store)
        self._prepared = False
        self.health = HealthMonitor()
        for name, max_silence_s in STAGE_MAX_SILENCE_S.items():
            self.health.register(name, max_silence_s)
        self.notifier = SystemdNotifier()
        self._stop = asyncio.Event()
        self._stack = contextlib.AsyncExitStack()
        self._t_start_s = time.monotonic()
        self._stage_tasks: set[asyncio.Task[Any]] = set()
        """Background tasks the stages started while entering (supervised by :meth:`run`)."""
        self._failure: str | None = None
        self.gc_pauses: GcPauses | None = None
        """Garbage-collector pauses while running (``serve`` installs it), summarised in the manifest."""

    def prepare(self) -> PayloadService:
        """Read the input files and build every stage (once; opens nothing).

        Raises :class:`ServiceInputError` naming the file when the dialect module, the signing
        key, the camera calibration or a terrain file is missing or corrupt.
        """
        if not self._prepared:
            try:
                self._build_stages()
            except (OSError, ValueError, DialectError) as exc:
                raise ServiceInputError(f"cannot build the payload from its profile's input files: {exc}") from exc
            self._prepared = True
        return self

    def _build_stages(self) -> None:
        cfg, given = self.cfg, self._given
        self.dialect = load_dialect("payload_app")
        state_dir = Path(cfg.service.state_dir)
        self.link = MavlinkLink(cfg.link, dialect=self.dialect,
                                signing_timestamp_file=state_dir / TIMESTAMP_FILE_NAME)
        self.timesync = TimeSync(cfg.timesync).attach(self.link)
        self.telemetry = TelemetryHistory(cfg.telemetry).attach(self.link)
        self.frames = given.frames if given.frames is not None else build_frame_source(
            cfg.sensors, clock=self.timesync, cameras=given.cameras, state_at=self._state_at
        )
        self.detector = given.detector if given.detector is not None else DetectionSwitch(
            DetectorRuntime(cfg.detector),
            missing_inputs=self._missing_inputs,
            enabled=cfg.control.detection_enabled_at_start,
        )
        self.locator = given.locator if given.locator is not None else Geolocator(cfg.geo)
        self.refit: InFlightBoresight | None = None
        """The in-flight boresight refit while the service runs (``geo.inflight_refit_s > 0``)."""
        self.link.subscribe("TERRAIN_REPORT", self._on_terrain_report, from_autopilot=True)
        self.link.subscribe("GLOBAL_POSITION_INT", self._on_position, from_autopilot=True)
        self.tracker = given.tracker if given.tracker is not None else Tracker(cfg.tracker)
        self.store = given.store if given.store is not None else SessionStore.create(
            cfg.report, state_dir, manifest=self._manifest())
        self.mirror_link = (
            MavlinkLink(self._mirror_link_settings(cfg), dialect=self.dialect,
                        signing_timestamp_file=state_dir / f"{TIMESTAMP_FILE_NAME}.mirror")
            if cfg.report.adsb_mirror_url else None
        )
        camera = self.locator.camera.intrinsics
        self.mission = build_mission_control(
            cfg.control, cfg.report, self.link, self.dialect, capture=self.frames.trigger, detector=self.detector,
            state_dir=state_dir, autopilot_url=cfg.link.url, store=self.store, mirror_link=self.mirror_link,
            signed=cfg.link.signing_key_file is not None, fov_deg=(camera.hfov_deg, camera.vfov_deg),
            parameters=payload_parameters(cfg.control, cfg.report, cfg.detector, cfg.tracker),
        )
        self.control, self.reporter, self.params = self.mission.server, self.mission.sink, self.mission.params
        self.params.on_change(self._on_parameter)
        for name in (PARAM_MIN_CONFIDENCE, PARAM_CONFIRM_HITS):
            self._on_parameter(name, self.params.get(name))
        self.pipeline = Pipeline(
            frames=self.frames, detector=self.detector, locator=self.locator, tracker=self.tracker,
            record=self.store, reporter=self.reporter, health=self.health,
        )
        self.companion = CompanionReporter(
            cfg.companion, self.link, self.dialect, component_id=cfg.link.supervisor_component_id,
            storage_dir=state_dir, post_warning=lambda text: self.control.outbox.post(text, SEVERITY_WARNING),
            link_bytes=self.link.byte_counts,
            link_type=LINK_TYPE_UART if self.link.url.kind == "serial" else LINK_TYPE_WIRED,
        )

    def _detector_median_ms(self) -> float | None:
        lat = self.detector.runtime.latency
        return lat.median_ms if lat else None

    def _frame_counts(self) -> dict[str, int]:
        h = self.frames.health()
        return {"sets": h.sets, "degraded": h.degraded_sets, "dropped": h.dropped_sets}


    @staticmethod
    def _mirror_link_settings(cfg: PayloadConfig) -> LinkSettings:
        """The autopilot link's settings for the ADS-B mirror: its own URL and its own tlog file
        (two writers appending to one tlog would interleave and rotate each other's file)."""
        tlog = cfg.link.tlog_file
        mirror_tlog = tlog.with_name(f"{tlog.stem}.mirror{tlog.suffix}") if tlog is not None else None
        return cfg.link.model_copy(update={"url": cfg.report.adsb_mirror_url, "tlog_file": mirror_tlog})

    def _on_parameter(self, name: str, value: float) -> None:
        """Ground-station parameters that tune running stages (their settings objects are frozen)."""
        if name == PARAM_MIN_CONFIDENCE:
            runtime = self.detector.runtime
            runtime.settings = runtime.settings.model_copy(update={"score_threshold": float(value)})
        elif name == PARAM_CONFIRM_HITS:
            self.tracker.settings = self.tracker.settings.model_copy(update={"confirm_hits": int(value)})

    def _on_position(self, msg: Any) -> None:
        """Positions drive distance triggering (trigger mode ``distance``, DO_SET_CAM_TRIGG_DIST)."""
        try:
            self.frames.trigger.update_position(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0)
        except ValueError as exc:
            log.debug("position not used for the trigger: %s", exc)

    def _on_terrain_report(self, msg: Any) -> None:
        """The autopilot's terrain database heights refine the ground under each detection."""
        if msg.loaded > 0 and math.isfinite(msg.terrain_height):
            self.locator.add_terrain_report(msg.lat / 1e7, msg.lon / 1e7, float(msg.terrain_height))

    # ---- inputs the pipeline needs ------------------------------------------------------------
    def _state_at(self, t_boot_ms: float) -> VehicleState | None:
        try:
            return self.telemetry.state_at(t_boot_ms)
        except TelemetryUnavailable:
            return None

    def _missing_inputs(self) -> list[str]:
        missing = self.frames.health().unusable
        if not self.link.connected:
            missing.append("telemetry")
        elif not self.timesync.converged:
            missing.append("timesync")
        return missing

    def _manifest(self) -> dict[str, Any]:
        return {
            "payload_app_version": __version__,
            "profile": self.cfg.service.profile,
            "config": json.loads(self.cfg.model_dump_json()),
            "model": str(self.cfg.detector.checkpoint or self.cfg.detector.untrained_preset),
        }

    # ---- lifecycle ----------------------------------------------------------------------------
    async def __aenter__(self) -> PayloadService:
        self.prepare()
        stack = self._stack
        before = asyncio.all_tasks()
        await stack.__aenter__()
        try:
            await stack.enter_async_context(self.store)
            await stack.enter_async_context(self.link)
            await stack.enter_async_context(self.timesync)
            if self.mirror_link is not None:
                await stack.enter_async_context(self.mirror_link)
            await stack.enter_async_context(self.mission)
            await stack.enter_async_context(self.companion)
            if self.cfg.geo.inflight_refit_s > 0 and isinstance(self.locator, Geolocator):
                self.refit = InFlightBoresight(
                    self.cfg.geo, lambda: self.store.session_dir, detecting=self.detector.detection_active,
                    apply=self.locator.recalibrate, tell=self.control.outbox.post, flush=self.store.flush)
                await stack.enter_async_context(self.refit)
            await self._load_model()
            stack.callback(self.detector.runtime.close)
            await stack.enter_async_context(self.frames)
        except BaseException:
            await stack.aclose()
            raise
        self._stage_tasks = {t for t in asyncio.all_tasks() - before if not t.done()}
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.notifier.stopping("stopping: flushing the flight record")
        self.control.outbox.post("payload stopping")
        self.store.update_manifest(timesync=dataclasses.asdict(self.timesync.status()),
                                   utc_source=self.timesync.utc_source,
                                   pipeline=dataclasses.asdict(self.pipeline.stats)
                                   | {"latencies_ms": None, "stages_ms": None},
                                   latency_ms=_latency_summary(self.pipeline.stats.latencies_ms or []),
                                   stages_ms=summarize_stages(self.pipeline.stats.stages_ms or []),
                                   detector_median_ms=self._detector_median_ms(),
                                   detector=self.detector.runtime.run_summary(),
                                   process_cpu_s=round(time.process_time(), 2),
                                   thread_cpu_s=thread_cpu_s(),
                                   gc_pauses_ms=self.gc_pauses.summary() if self.gc_pauses else None,
                                   frames=self._frame_counts(),
                                   inflight_boresight=None if self.refit is None else self.refit.summary())
        await self._stack.aclose()
        self.notifier.close()

    async def _load_model(self) -> None:
        """Load and warm up the model off the loop, telling systemd we are still starting (capped)."""
        self.notifier.status("loading the detector model")
        task = asyncio.create_task(asyncio.to_thread(self.detector.warm_up))
        # A fatal model error ends start-up with its message.
        await await_extending_start(task, self.notifier, self.cfg.service.start_extend_max_s)

    def request_stop(self) -> None:
        self._stop.set()

    def fail(self, reason: str) -> None:
        """Stop the service as failed (the first reason is kept): :meth:`run` raises ServiceFailure."""
        if self._failure is None:
            self._failure = reason
        self._stop.set()

    def on_loop_exception(self, loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        """Event-loop exception handler (``serve`` installs it): log with traceback; an exception fails."""
        loop.default_exception_handler(context)
        exc = context.get("exception")
        if exc is not None:
            self.fail(f"event loop: {context.get('message', 'unhandled exception')}: {type(exc).__name__}: {exc}")

    async def run(self, duration_s: float | None = None) -> None:
        """Run until stopped (signal, :meth:`request_stop`) or ``duration_s`` elapsed.

        Raises :class:`ServiceFailure` (after the same orderly stop) when the pipeline, the
        housekeeping or a stage's background task ended with an exception, or :meth:`fail` was called.
        """
        for name in STAGE_MAX_SILENCE_S:  # start-up (model load) does not count as silence
            self.health.beat(name)
        self.notifier.ready(self.status_line())
        log.info("payload ready: %s", self.status_line())
        pipeline = asyncio.create_task(self.pipeline.run(), name="pipeline")
        house = asyncio.create_task(self._housekeeping(), name="housekeeping")
        stop = asyncio.create_task(self._stop.wait(), name="stop-request")
        try:
            await self._supervise({pipeline, house}, stop, duration_s)
        finally:
            self.frames.trigger.stop_capture()
            ours: set[asyncio.Task[Any]] = {pipeline, house, stop}
            for task in ours:
                task.cancel()
            done, pending = await asyncio.wait(ours, timeout=self.cfg.service.stop_timeout_s)
            for ended in done:
                if not ended.cancelled() and ended.exception() is not None and self._failure is None:
                    self._task_failed(ended)
            if pending:
                log.error("still running after service.stop_timeout_s: %s", ", ".join(t.get_name() for t in pending))
        if self._failure is not None:
            raise ServiceFailure(self._failure)

    async def _supervise(self, own: set[asyncio.Task[Any]], stop: asyncio.Task[Any], duration_s: float | None) -> None:
        """Wait for stop or ``duration_s``; any failed task (or one of ``own`` ending at all) fails the service."""
        loop = asyncio.get_running_loop()
        deadline = None if duration_s is None else loop.time() + duration_s
        waiting = {*own, *self._stage_tasks, stop}
        while True:
            timeout = None if deadline is None else max(0.0, deadline - loop.time())
            done, waiting = await asyncio.wait(waiting, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
            if not done or stop in done:
                return
            for task in done:
                if not task.cancelled() and task.exception() is not None:
                    self._task_failed(task)
                    return
                if task in own:  # the pipeline and the housekeeping never end by themselves
                    self.fail(f"task {task.get_name()!r} ended unexpectedly")
                    return
                # a stage's one-shot task (e.g. the message-rate requests) finished normally

    def _task_failed(self, task: asyncio.Task[Any]) -> None:
        exc = task.exception()
        assert exc is not None
        log.error("task %r failed; stopping the service", task.get_name(), exc_info=exc)
        self.fail(f"task {task.get_name()!r} failed: {type(exc).__name__}: {exc}")

    async def _housekeeping(self) -> None:
        """Feed the watchdog while every stage progresses; publish STATUS once a second."""
        interval_s = min(1.0, watchdog_interval_s() or 1.0)
        next_status = 0.0
        while True:
            self.health.beat("loop")
            self.health.pause("detector", not self.detector.detection_active())
            hang_after_s = self.cfg.service.inject_hang_after_s
            if hang_after_s is not None and time.monotonic() - self._t_start_s > hang_after_s:
                log.error("injected hang (service.inject_hang_after_s): blocking the event loop")
                time.sleep(10**6)
            stalled = self.health.stalled()
            if stalled:
                log.warning("stalled: %s; not feeding the watchdog", ", ".join(s.name for s in stalled))
            else:
                self.notifier.watchdog()
            if time.monotonic() >= next_status:
                self.notifier.status(self.status_line())
                next_status = time.monotonic() + 1.0
            await asyncio.sleep(interval_s)

    def status_line(self) -> str:
        """One line for systemd STATUS= and logs: rate, latency, tracks, drops, time sync."""
        src = self.frames.health()
        lat = self.detector.runtime.latency
        ts = self.timesync.status()
        detection = "on" if self.detector.enabled else "off"
        if not self.detector.detector_ready():
            detection += " (warming)"
        offset = f"{ts.offset_ns / 1e6:.1f} ms" if ts.converged and ts.offset_ns is not None else "unsynced"
        parts = [
            f"detection {detection}",
            f"frames {src.sets} ({src.degraded_sets} degraded, {src.dropped_sets} dropped)",
            f"detector {lat.median_ms:.0f} ms" if lat else "detector -",
            f"tracks {self.pipeline.stats.last_tracks}",
            f"timesync {offset}",
            f"link {'up' if self.link.connected else 'down'}",
        ]
        return " | ".join(parts)

    def reload(self) -> None:
        """SIGHUP: re-read the profile; apply live-safe changes, log what needs a restart."""
        if self.config_path is None:
            log.warning("SIGHUP: no config file to reload (started with defaults)")
            return
        self.notifier.reloading()
        try:
            try:
                new = load_config(self.config_path)
            except ConfigError as exc:
                log.error("SIGHUP: new config rejected, keeping the running one:\n%s", exc)
                return
            applied, restart = apply_reload(self, new)
            # Later reloads compare with what runs now: the applied keys from ``new``, the rest as before.
            self.cfg = reloaded_config(self.cfg, new, applied)
            log.info("SIGHUP: applied %s; needs a restart: %s", applied or "nothing", restart or "nothing")
        finally:
            self.notifier.ready(self.status_line())


def _latency_summary(latencies_ms: list[float]) -> dict[str, float | int | None]:
    """Median and p95 of the trigger-to-report latencies (ms) for the session manifest."""
    if not latencies_ms:
        return {"n": 0, "median": None, "p95": None}
    ordered = sorted(latencies_ms)
    return {"n": len(ordered), "median": ordered[len(ordered) // 2],
            "p95": ordered[min(len(ordered) - 1, math.ceil(0.95 * len(ordered)) - 1)]}


def build_service(cfg: PayloadConfig, *, cameras: Sequence[Camera] | None = None,
                  config_path: Path | None = None, frames: FrameSource | None = None,
                  detector: DetectionSwitch | None = None, locator: Geolocator | None = None,
                  tracker: Tracker | None = None, store: SessionStore | None = None) -> PayloadService:
    """The payload service whose stages are built from ``cfg`` (no I/O until :meth:`~PayloadService.prepare`).

    ``cameras`` replaces the configured sensors (SITL, tests). As torchvision's model builders
    do, each pipeline stage can be replaced by passing it (``frames``, ``detector``,
    ``locator``, ``tracker``, ``store``); the others are built from ``cfg``.
    """
    return PayloadService(cfg, cameras=cameras, config_path=config_path, frames=frames, detector=detector,
                          locator=locator, tracker=tracker, store=store)


async def serve(cfg: PayloadConfig, *, config_path: Path | None = None, duration_s: float | None = None) -> int:
    if cfg.sensors.source == "synthetic":
        # The synthetic world renders on the autopilot stub's true clock and trajectory, which
        # only `sitl run` (one process with the stub) has.
        raise ValueError("sensors.source = 'synthetic' runs inside 'payload-app sitl run'; for a "
                         "standalone service use source = 'network' (cameras of `payload-app sitl up`, "
                         "config/sitl.toml), 'opencv' (cameras) or 'replay' (a recorded session or dataset)")
    service = build_service(cfg, config_path=config_path)
    loop = asyncio.get_running_loop()
    loop.set_exception_handler(service.on_loop_exception)
    loop.add_signal_handler(signal.SIGTERM, service.request_stop)
    loop.add_signal_handler(signal.SIGINT, service.request_stop)
    loop.add_signal_handler(signal.SIGHUP, service.reload)
    async with service:
        # the process is the service's alone: keep the cyclic GC off the start-up heap (torch,
        # the model: ~460k objects, ~0.2 s of CPU per full collection with the GIL held) and
        # record the pauses that remain in the session manifest
        frozen = freeze_startup_objects()
        service.gc_pauses = GcPauses().install()
        log.info("garbage collector: %d start-up objects frozen", frozen)
        try:
            await service.run(duration_s)
        finally:  # leave the interpreter as found (tests run the service in their own process)
            service.gc_pauses.uninstall()
            gc.unfreeze()
    log.info("payload stopped cleanly")
    return 0


def run_service(cfg: PayloadConfig, *, config_path: Path | None = None, duration_s: float | None = None) -> int:
    """Entry point of ``payload-app run``; fatal start-up errors and failures exit 1 with a clear message."""
    logging.getLogger().setLevel(cfg.service.log_level)
    try:
        return asyncio.run(serve(cfg, config_path=config_path, duration_s=duration_s))
    except ServiceFailure as exc:
        print(f"payload-app: stopped on a failure: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except (OSError, ValueError, RuntimeError) as exc:
        print(f"payload-app: cannot start: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILURE
