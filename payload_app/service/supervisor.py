"""The composition root: build every stage from the config and own their lifecycle.

:func:`build_pipeline` constructs (no I/O); entering the returned :class:`PayloadService`
starts the resources in data-flow order on one :class:`contextlib.AsyncExitStack` (flight
record, MAVLink link, time sync, mission control, reports, frame source) and closes them in
reverse. The model loads in a worker thread after the link is up, so the payload's components
heartbeat within seconds of start while commands get IN_PROGRESS / TEMPORARILY_REJECTED.
READY=1 goes to systemd once the model has loaded and run once; WATCHDOG=1 only while every
stage makes progress (:class:`HealthMonitor`).

Signals: SIGTERM/SIGINT stop gracefully (stop triggers, drain the pipeline, flush the store,
final STATUSTEXT) within ``service.stop_timeout_s``; SIGHUP re-reads the profile, applies what
is safe to change live and logs what needs a restart.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from payload_app import __version__
from payload_app.config import ConfigError, PayloadConfig, load_config
from payload_app.detect.runtime import DetectorRuntime
from payload_app.geo.geolocate import Geolocator
from payload_app.mavlink.dialect import load_dialect
from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.telemetry import TelemetryHistory, TelemetryUnavailable
from payload_app.mavlink.timesync import TimeSync
from payload_app.pipeline import Pipeline
from payload_app.report.store import SessionStore
from payload_app.sensors.build import build_frame_source
from payload_app.sensors.camera import Camera
from payload_app.sensors.source import FrameSource
from payload_app.service.detection_switch import DetectionSwitch
from payload_app.service.health import HealthMonitor
from payload_app.service.mission_control import build_mission_control
from payload_app.service.reload import apply_reload
from payload_app.service.sdnotify import SystemdNotifier, watchdog_interval_s
from payload_app.track.tracker import Tracker
from payload_app.types import VehicleState

log = logging.getLogger(__name__)

PARAM_MIN_CONFIDENCE = "DET_MIN_CONF"
PARAM_CONFIRM_HITS = "TRK_CONFIRM_HITS"

STAGE_MAX_SILENCE_S = {"frames": 10.0, "detector": 60.0, "loop": 5.0}
"""A stage silent for longer than this (while not paused) stops the watchdog."""


class PayloadService:
    """Every stage of the payload, built from one config (see the module doc)."""

    def __init__(self, cfg: PayloadConfig, *, cameras: Sequence[Camera] | None = None,
                 config_path: Path | None = None) -> None:
        self.cfg = cfg
        self.config_path = config_path
        self.dialect = load_dialect("payload_app")
        self.health = HealthMonitor()
        for name, max_silence_s in STAGE_MAX_SILENCE_S.items():
            self.health.register(name, max_silence_s)
        self.notifier = SystemdNotifier()

        self.link = MavlinkLink(cfg.link, dialect=self.dialect)
        self.timesync = TimeSync(cfg.timesync).attach(self.link)
        self.telemetry = TelemetryHistory(cfg.telemetry).attach(self.link)
        self.frames: FrameSource = build_frame_source(
            cfg.sensors, clock=self.timesync, cameras=cameras, state_at=self._state_at
        )
        self.detector = DetectionSwitch(
            DetectorRuntime(cfg.detector),
            missing_inputs=self._missing_inputs,
            enabled=cfg.control.detection_enabled_at_start,
        )
        self.locator = Geolocator(cfg.geo)
        self.link.subscribe("TERRAIN_REPORT", self._on_terrain_report, from_autopilot=True)
        self.tracker = Tracker(cfg.tracker)
        state_dir = Path(cfg.service.state_dir)
        self.store = SessionStore.create(cfg.report, state_dir, manifest=self._manifest())
        self.mirror_link = (
            MavlinkLink(cfg.link.model_copy(update={"url": cfg.report.adsb_mirror_url}), dialect=self.dialect)
            if cfg.report.adsb_mirror_url else None
        )
        camera = self.locator.camera.intrinsics
        self.mission = build_mission_control(
            cfg.control, cfg.report, self.link, self.dialect, capture=self.frames.trigger, detector=self.detector,
            state_dir=state_dir, autopilot_url=cfg.link.url, store=self.store, mirror_link=self.mirror_link,
            signed=cfg.link.signing_key_file is not None, fov_deg=(camera.hfov_deg, camera.vfov_deg),
        )
        self.control, self.reporter, self.params = self.mission.server, self.mission.sink, self.mission.params
        self.params.on_change(self._on_parameter)
        for name in (PARAM_MIN_CONFIDENCE, PARAM_CONFIRM_HITS):
            self._on_parameter(name, self.params.get(name))
        self.pipeline = Pipeline(
            frames=self.frames, detector=self.detector, locator=self.locator, tracker=self.tracker,
            recorder=self.store, reporter=self.reporter, gate=self.detector, health=self.health,
        )
        self._stop = asyncio.Event()
        self._stack = contextlib.AsyncExitStack()
        self._t_start_s = time.monotonic()

    def _on_parameter(self, name: str, value: float) -> None:
        """Ground-station parameters that tune running stages (their settings objects are frozen)."""
        if name == PARAM_MIN_CONFIDENCE:
            runtime = self.detector.runtime
            runtime.settings = runtime.settings.model_copy(update={"score_threshold": float(value)})
        elif name == PARAM_CONFIRM_HITS:
            self.tracker.settings = self.tracker.settings.model_copy(update={"confirm_hits": int(value)})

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
        missing = [cam.name for cam in self.frames.health().cameras if not cam.connected]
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
        stack = self._stack
        await stack.__aenter__()
        try:
            stack.push_async_callback(asyncio.to_thread, self.store.close)
            await stack.enter_async_context(self.link)
            await stack.enter_async_context(self.timesync)
            if self.mirror_link is not None:
                await stack.enter_async_context(self.mirror_link)
            await stack.enter_async_context(self.mission)
            await self._load_model()
            stack.callback(self.detector.runtime.close)
            await stack.enter_async_context(self.frames)
        except BaseException:
            await stack.aclose()
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.notifier.stopping("stopping: flushing the flight record")
        self.control.outbox.post("payload stopping")
        self.store.update_manifest(timesync=dataclasses.asdict(self.timesync.status()),
                                   utc_source=self.timesync.utc_source,
                                   pipeline=dataclasses.asdict(self.pipeline.stats) | {"latencies_ms": None})
        await self._stack.aclose()
        self.notifier.close()

    async def _load_model(self) -> None:
        """Load and warm up the model off the loop, telling systemd we are still starting."""
        self.notifier.status("loading the detector model")
        task = asyncio.create_task(asyncio.to_thread(self.detector.warm_up))
        while not task.done():
            self.notifier.extend_timeout(30)
            await asyncio.wait({task}, timeout=5)
        task.result()  # a fatal model error ends start-up with its message

    def request_stop(self) -> None:
        self._stop.set()

    async def run(self, duration_s: float | None = None) -> None:
        """Run until stopped (signal, :meth:`request_stop`) or ``duration_s`` elapsed."""
        for name in STAGE_MAX_SILENCE_S:  # start-up (model load) does not count as silence
            self.health.beat(name)
        self.notifier.ready(self.status_line())
        log.info("payload ready: %s", self.status_line())
        pipeline = asyncio.create_task(self.pipeline.run(), name="pipeline")
        house = asyncio.create_task(self._housekeeping(), name="housekeeping")
        stop = asyncio.create_task(self._stop.wait())
        try:
            done, _ = await asyncio.wait({pipeline, stop}, timeout=duration_s,
                                         return_when=asyncio.FIRST_COMPLETED)
            if pipeline in done:
                pipeline.result()  # the pipeline never ends by itself: surface why
        finally:
            self.frames.trigger.stop_capture()
            for task in (pipeline, house, stop):
                task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await asyncio.wait_for(asyncio.gather(pipeline, house, stop, return_exceptions=True),
                                       self.cfg.service.stop_timeout_s)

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
        try:
            new = load_config(self.config_path)
        except ConfigError as exc:
            log.error("SIGHUP: new config rejected, keeping the running one:\n%s", exc)
            return
        applied, restart = apply_reload(self, new)
        log.info("SIGHUP: applied %s; needs a restart: %s", applied or "nothing", restart or "nothing")


def build_pipeline(cfg: PayloadConfig, *, cameras: Sequence[Camera] | None = None,
                   config_path: Path | None = None) -> PayloadService:
    """Build every stage from ``cfg``; ``cameras`` replaces the configured sensors (SITL, tests)."""
    return PayloadService(cfg, cameras=cameras, config_path=config_path)


async def serve(cfg: PayloadConfig, *, config_path: Path | None = None, duration_s: float | None = None) -> int:
    if cfg.sensors.source == "synthetic":
        # The synthetic world renders on the autopilot stub's true clock and trajectory, which
        # only `sitl run` (one process with the stub) has.
        raise ValueError("sensors.source = 'synthetic' runs inside 'payload-app sitl run'; for a standalone "
                         "service use source = 'opencv' (cameras) or 'replay' (a recorded session or dataset)")
    service = build_pipeline(cfg, config_path=config_path)
    loop = asyncio.get_running_loop()
    loop.add_signal_handler(signal.SIGTERM, service.request_stop)
    loop.add_signal_handler(signal.SIGINT, service.request_stop)
    loop.add_signal_handler(signal.SIGHUP, service.reload)
    async with service:
        await service.run(duration_s)
    log.info("payload stopped cleanly")
    return 0


def run_service(cfg: PayloadConfig, *, config_path: Path | None = None, duration_s: float | None = None) -> int:
    """Entry point of ``payload-app run``; fatal start-up errors exit 1 with a clear message."""
    logging.getLogger().setLevel(cfg.service.log_level)
    try:
        return asyncio.run(serve(cfg, config_path=config_path, duration_s=duration_s))
    except (OSError, ValueError, RuntimeError) as exc:
        print(f"payload-app: cannot start: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
