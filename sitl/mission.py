"""``payload-app sitl run``: the whole SITL mission in one process, scored against truth.

Parts, all real and talking over UDP on 127.0.0.1 through the hub:

* the UDP hub (:class:`sitl.hub.UdpHub`) ground tools also connect to;
* the autopilot stub flying the scenario (:class:`sitl.autopilot.stub.AutopilotStub`);
* the synthetic tri-modal cameras rendering the world along the stub's TRUE trajectory
  (:mod:`sitl.world.live`), each render's visible vehicles kept as truth;
* the payload service exactly as ``payload-app run`` builds it (:func:`build_pipeline`);
* the ground tool (:class:`payload_app.report.gcs.GroundTool`), which switches detection on with
  MAV_CMD_USER_1 as a pilot would and records every report it decodes.

Outputs in ``out_dir``: ``truth.geojson`` (one Point per visible vehicle per frame time),
``reports.geojson`` (every report as received), ``detections.geojson`` (single geolocated
detections), ``state/sessions/*/record.sqlite`` (the flight record), ``map.png`` (truth vs
reported tracks), ``track_eval.png`` (truth vs reports, error histograms), ``metrics.json`` and
``metrics_track.json`` (the summary's numbers).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import sqlite3
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from payload_app.config import PayloadConfig, load_config
from payload_app.geo.frames import GeoOrigin
from payload_app.geo.geolocate import build_camera
from payload_app.mavlink.dialect import load_dialect
from payload_app.report.gcs import GroundTool
from payload_app.sensors.camera import Camera
from payload_app.service.supervisor import PayloadService, build_pipeline
from payload_app.track.evaluate import evaluate_run_dir
from sitl.autopilot.stub import AutopilotStub
from sitl.hub import UdpHub
from sitl.paths import DEFAULT_CONFIG, DEFAULT_SCENARIO, REPO_ROOT
from sitl.scenario import Scenario, load_scenario
from sitl.world.live import SyntheticScene, synthetic_cameras
from sitl.world.renderer import RenderedFrame, Renderer
from sitl.world.world import World

log = logging.getLogger(__name__)

MAV_CMD_USER_1 = 31010
SUPERVISOR_COMPONENT = 191


@dataclass(frozen=True)
class MissionOptions:
    """What to fly and where to write; ``hub_port`` 14550 lets outside ground tools join."""

    out_dir: Path
    duration_s: float = 60.0
    scenario_path: Path = DEFAULT_SCENARIO
    config_path: Path = DEFAULT_CONFIG
    hub_port: int = 14550
    seed: int = 0
    progress_every_s: float = 5.0
    config_overrides: dict[str, str] = field(default_factory=dict)
    """Extra ``PAYLOAD_SECTION__KEY`` overrides (tests, benchmarks)."""


@dataclass(frozen=True)
class TruthFrame:
    """The vehicles visible in one rendered frame, at the frame's exposure instant."""

    t_unix_s: float
    vehicles: tuple[tuple[int, float, float, float], ...]
    """(vehicle_id, lat_deg, lon_deg, alt_amsl_m) of every labelled (visible) vehicle."""


class TruthRecordingScene(SyntheticScene):
    """A :class:`SyntheticScene` that keeps the truth of every frame it renders."""

    def __init__(self, *args: Any, unix_of_mono_ns: Callable[[int], float], **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._unix_of_mono_ns = unix_of_mono_ns
        self.truth_frames: list[TruthFrame] = []

    def frame_for(self, t_trigger_mono_ns: int) -> RenderedFrame:
        renders = self.renders
        frame = super().frame_for(t_trigger_mono_ns)
        if self.renders != renders:  # a new render, not a cached one
            exposure_ns = int(t_trigger_mono_ns) + round(self.settings.latency_ms * 1e6)
            visible = tuple(
                (b.vehicle_id, b.truth.lat_deg, b.truth.lon_deg, b.truth.alt_amsl_m)
                for b in frame.truth if b.labelled
            )
            with self._lock:
                self.truth_frames.append(TruthFrame(self._unix_of_mono_ns(exposure_ns), visible))
        return frame


def unix_of_mono_ns(t_mono_ns: int) -> float:
    """Local monotonic ns -> UNIX seconds, through the local clocks' current offset."""
    return time.time() + (t_mono_ns - time.monotonic_ns()) / 1e9


def payload_config(opts: MissionOptions) -> PayloadConfig:
    """The demo profile pointed at this run's hub and output directory.

    Relative paths of the shipped profile (model, calibration) are taken from the repository,
    so ``sitl run`` works from any directory.
    """
    environ = {
        **os.environ,
        "PAYLOAD_LINK__URL": f"udpout:127.0.0.1:{opts.hub_port}",
        "PAYLOAD_SERVICE__STATE_DIR": str(opts.out_dir / "state"),
        **opts.config_overrides,
    }
    cfg = load_config(opts.config_path, environ=environ)
    repo_paths = {"PAYLOAD_DETECTOR__CHECKPOINT": cfg.detector.checkpoint,
                  "PAYLOAD_SENSORS__CALIBRATION_FILE": cfg.sensors.calibration_file}
    for name, value in repo_paths.items():
        if value is not None and name not in environ and not Path(value).is_absolute() and not Path(value).exists():
            environ[name] = f'"{REPO_ROOT / value}"'
    return load_config(opts.config_path, environ=environ)


def build_scene(scenario: Scenario, cfg: PayloadConfig, stub: AutopilotStub, seed: int) -> TruthRecordingScene:
    """The world of the scenario rendered through the payload's nominal camera model."""
    o = scenario.origin
    world = World(scenario.world, origin=GeoOrigin(o.lat_deg, o.lon_deg, o.alt_amsl_m))
    renderer = Renderer(world, build_camera(cfg.geo))
    return TruthRecordingScene(renderer, stub.trajectory, stub.sim_time_from_mono_ns, seed=seed,
                               unix_of_mono_ns=unix_of_mono_ns)


async def switch_detection_on(gcs: GroundTool, service: PayloadService, timeout_s: float = 60.0) -> bool:
    """Send MAV_CMD_USER_1 (on) like a pilot, repeating (harmless) until the payload has switched."""
    dialect = load_dialect("payload_app")
    deadline = time.monotonic() + timeout_s
    acks = gcs.message_counts["COMMAND_ACK"]
    while time.monotonic() < deadline:
        gcs.send(dialect.MAVLink_command_long_message(1, SUPERVISOR_COMPONENT, MAV_CMD_USER_1, 0, 1, 0, 0, 0, 0, 0, 0))
        await gcs.wait_for("COMMAND_ACK", count=acks + 1, timeout_s=2.0)
        acks = gcs.message_counts["COMMAND_ACK"]
        if service.detector.detection_active():
            print("ground tool: detection switched on (MAV_CMD_USER_1)", flush=True)
            return True
        await asyncio.sleep(1.0)
    return False


async def _progress(service: PayloadService, gcs: GroundTool, every_s: float, t0: float) -> None:
    while True:
        await asyncio.sleep(every_s)
        tracks = len({r.track_id for r in gcs.reports if r.track_id is not None})
        print(f"[{time.monotonic() - t0:5.0f} s] {service.status_line()} | ground tool: {len(gcs.reports)} reports, "
              f"{tracks} vehicles", flush=True)


@dataclass
class MissionParts:
    """The running parts of a mission, handed to a :data:`MissionScript` while it flies."""

    opts: MissionOptions
    hub: UdpHub
    stub: AutopilotStub
    scene: TruthRecordingScene
    cameras: tuple[Camera, ...]
    service: PayloadService
    gcs: GroundTool
    t_run_mono_s: float = 0.0
    """``time.monotonic()`` when the service started running (the mission clock's zero)."""


MissionScript = Callable[[MissionParts], Coroutine[Any, Any, None]]
"""Runs beside the mission (fault injection, sampling); cancelled when the mission ends."""


@dataclass(frozen=True)
class MissionResult:
    metrics: dict[str, Any]
    parts: MissionParts
    session_db: Path
    errors: tuple[str, ...]
    """Exceptions of ``service.run`` or of the script (empty: none)."""


async def fly(
    opts: MissionOptions, *, wrap_camera: Callable[[Camera], Camera] | None = None,
    script: MissionScript | None = None,
) -> MissionResult:
    """Fly the mission and write every output (metrics also in ``metrics.json``).

    ``wrap_camera`` wraps each synthetic camera (e.g. a camera that can be killed);
    ``script(parts)`` starts once the payload runs and is cancelled when the mission ends.
    """
    opts.out_dir.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(opts.scenario_path)
    cfg = payload_config(opts)
    t0 = time.monotonic()
    errors: list[str] = []
    async with UdpHub(port=opts.hub_port) as hub:
        stub = AutopilotStub(scenario, url=f"udpout:127.0.0.1:{opts.hub_port}", seed=opts.seed,
                             truth_path=opts.out_dir / "autopilot_truth.jsonl").start()
        try:
            scene = build_scene(scenario, cfg, stub, opts.seed)
            cameras: tuple[Camera, ...] = tuple(synthetic_cameras(scene))
            if wrap_camera is not None:
                cameras = tuple(wrap_camera(c) for c in cameras)
            service = build_pipeline(cfg, cameras=cameras, config_path=opts.config_path)
            async with GroundTool(f"udpout:127.0.0.1:{opts.hub_port}") as gcs, service:
                print(f"payload ready after {time.monotonic() - t0:.1f} s; flying {opts.duration_s:.0f} s", flush=True)
                parts = MissionParts(opts, hub, stub, scene, cameras, service, gcs, time.monotonic())
                helpers = [asyncio.create_task(_progress(service, gcs, opts.progress_every_s, t0)),
                           asyncio.create_task(switch_detection_on(gcs, service))]
                if script is not None:
                    helpers.append(asyncio.create_task(script(parts)))
                try:
                    await service.run(opts.duration_s)
                except Exception as exc:  # reported with the result: the caller decides
                    errors.append(f"service.run: {type(exc).__name__}: {exc}")
                finally:
                    for task in helpers:
                        task.cancel()
                    ended = await asyncio.gather(*helpers, return_exceptions=True)
                    errors += [f"script: {type(e).__name__}: {e}" for e in ended[2:]
                               if isinstance(e, Exception) and not isinstance(e, asyncio.CancelledError)]
                await asyncio.sleep(0.5)  # the last reports in flight
            gcs.write_geojson(opts.out_dir / "reports.geojson")
            gcs.write_map(opts.out_dir / "map.png")
            stats = service.pipeline.stats
            source = service.frames.health()
        finally:
            stub.stop()
    write_truth_geojson(scene.truth_frames, opts.out_dir / "truth.geojson")
    session_db = service.store.db_path
    write_detections_geojson(session_db, opts.out_dir / "detections.geojson")
    metrics = summarize(opts, gcs, stats.latencies_ms or [], source.sets, source.dropped_sets, session_db)
    (opts.out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return MissionResult(metrics, parts, session_db, tuple(errors))


def write_truth_geojson(frames: list[TruthFrame], path: Path) -> None:
    features = [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [lon, lat, alt]},
         "properties": {"vehicle_id": vid, "t_unix_s": f.t_unix_s}}
        for f in frames for vid, lat, lon, alt in f.vehicles
    ]
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}) + "\n")


def write_detections_geojson(db_path: Path, path: Path) -> None:
    """Single geolocated detections from the flight record (time from their frame set)."""
    with contextlib.closing(sqlite3.connect(f"file:{db_path}?mode=ro", uri=True)) as db:
        rows = db.execute(
            "SELECT d.lat_deg, d.lon_deg, d.alt_amsl_m, d.h_acc_m, d.score, f.t_unix_s FROM detections d "
            "JOIN frame_sets f ON f.seq = d.frame_seq WHERE d.lat_deg IS NOT NULL AND f.t_unix_s IS NOT NULL"
        ).fetchall()
    features = [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [lon, lat, alt]},
         "properties": {"t_unix_s": t, "h_acc_m": h_acc, "score": score}}
        for lat, lon, alt, h_acc, score, t in rows
    ]
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}) + "\n")


def summarize(opts: MissionOptions, gcs: GroundTool, latencies_ms: list[float], frame_sets: int,
              dropped: int, session_db: Path) -> dict[str, Any]:
    track_metrics = evaluate_run_dir(opts.out_dir)
    lat = np.asarray(latencies_ms, dtype=float)
    return {
        "duration_s": opts.duration_s,
        "scenario": str(opts.scenario_path),
        "vehicles_reported": len({r.track_id for r in gcs.reports if r.track_id is not None}),
        "reports_received": len(gcs.reports),
        "frame_sets": frame_sets,
        "frames_dropped": dropped,
        "trigger_to_report_latency_ms": {
            "median": float(np.median(lat)) if lat.size else None,
            "p95": float(np.percentile(lat, 95)) if lat.size else None,
        },
        "tracking": track_metrics,
        "session_db": str(session_db),
    }


def print_summary(metrics: dict[str, Any], out_dir: Path) -> None:
    t = metrics["tracking"]
    lat = metrics["trigger_to_report_latency_ms"]

    def num(v: Any, fmt: str = ".2f") -> str:
        return "n/a" if v is None else format(v, fmt)

    single, tracks, mot = t.get("detections", {}), t.get("reports", {}), t.get("tracking", {})
    print(f"""
SITL mission summary ({metrics['duration_s']:.0f} s, {Path(metrics['scenario']).name})
  vehicles reported        {metrics['vehicles_reported']} ({metrics['reports_received']} reports received)
  geolocation, detections  CEP50 {num(single.get('cep50_m'))} m, R95 {num(single.get('r95_m'))} m
  geolocation, reports     CEP50 {num(tracks.get('cep50_m'))} m, R95 {num(tracks.get('r95_m'))} m
  tracking                 MOTA {num(mot.get('MOTA'), '.3f')}, IDF1 {num(mot.get('IDF1'), '.3f')}, \
HOTA {num(mot.get('HOTA'), '.3f')}
  trigger-to-report        median {num(lat['median'], '.0f')} ms, p95 {num(lat['p95'], '.0f')} ms
  frame sets               {metrics['frame_sets']} ({metrics['frames_dropped']} dropped)
  outputs                  {out_dir}/ (truth.geojson, reports.geojson, map.png, metrics.json, state/)
""")
