"""``payload-app sitl run``: the whole SITL mission in one process, scored against truth.

Parts, all real and talking over UDP on 127.0.0.1 through the hub:

* the UDP hub (:class:`sitl.hub.UdpHub`) ground tools also connect to;
* the autopilot stub flying the scenario (:class:`sitl.autopilot.stub.AutopilotStub`);
* the synthetic tri-modal cameras rendering the world along the stub's TRUE trajectory through
  the TRUE camera and exposure time (:mod:`sitl.world.live`, :mod:`sitl.world.true_camera`),
  each render's complete truth kept (:mod:`sitl.run_truth`);
* the payload service exactly as ``payload-app run`` builds it (:func:`build_service`);
* the ground tool (:class:`payload_app.report.gcs.GroundTool`), which records every report it
  decodes and, as a pilot would, uploads and starts the scenario's plan (``mission_file``, or
  ``MissionOptions.mission_path``; its items switch detection) or, for a scripted scenario,
  switches detection on with MAV_CMD_USER_1.

Outputs in ``out_dir``: ``roads.geojson`` (the street centre lines, under ``map.png``),
``truth.geojson`` (every vehicle within the camera footprint + 100 m per
frame time, with ``visible``; see :mod:`sitl.run_truth`), ``terrain.tif`` (the world's DEM, which
the payload is pointed at), ``truth_errors.json`` (the error budget as realised),
``exposures.jsonl`` (each frame's true exposure, for the frame-to-pose time error; see
:mod:`sitl.cameras.timing`),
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
from payload_app.geo.frames import GeoOrigin, ned_to_geodetic
from payload_app.geo.geolocate import build_camera
from payload_app.geo.settings import GeoSettings
from payload_app.mavlink.dialect import load_dialect
from payload_app.missions.plan_file import read_plan
from payload_app.missions.upload import attach, fly_plan
from payload_app.report.gcs import GroundTool
from payload_app.report.mission_log import detection_intervals, detection_switches
from payload_app.sensors.camera import Camera
from payload_app.service.payload_service import PayloadService, build_service
from payload_app.track.evaluate import RECALL_CAUSES, evaluate_run_dir
from payload_app.track.run_files import INTERVALS_FILE, write_intervals
from sitl.autopilot.stub import AutopilotStub
from sitl.cameras.timing import TrueExposure, frame_to_pose_summary, write_exposures
from sitl.hub import UdpHub
from sitl.paths import DEFAULT_CONFIG, DEFAULT_SCENARIO, REPO_ROOT
from sitl.pose_error import pose_error_summary
from sitl.post_flight import summary_lines as post_flight_lines
from sitl.run_truth import TruthRecordingScene, truth_errors, write_truth_errors, write_truth_geojson
from sitl.scenario import Scenario, load_scenario
from sitl.start_gate import start_when
from sitl.world.dem import write_dem
from sitl.world.live import synthetic_cameras
from sitl.world.renderer import Renderer
from sitl.world.world import World

log = logging.getLogger(__name__)

MAV_CMD_USER_1 = 31010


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
    payload_terrain: bool = True
    """Point the payload at the world's exported DEM (``geo.terrain_file``); False: it assumes
    flat ground (unless its profile names a terrain source)."""
    mission_path: Path | None = None
    """A QGroundControl plan to fly instead of the scenario's ``mission_file`` / scripted survey."""
    use_mission_file: bool = True
    """False: ignore the scenario's ``mission_file`` and fly its scripted survey, detection switched on
    from the ground at once (benchmarks and fault tests, which need detection on from the start)."""
    render_ahead: bool = True
    """The separately running sim renders each periodic trigger's exposure ahead of it
    (:mod:`sitl.cameras.rig`); False: only after the trigger, the render time adding to latency."""
    start_at_sim_s: float | None = None
    """The pilot starts the flight (plan, or detection on) no earlier than this autopilot sim time,
    so runs of one seed meet the same traffic whatever their start-up took (:mod:`sitl.start_gate`);
    None: as soon as the payload serves."""



def unix_of_mono_ns(t_mono_ns: int) -> float:
    """Local monotonic ns -> UNIX seconds, through the local clocks' current offset."""
    return time.time() + (t_mono_ns - time.monotonic_ns()) / 1e9


def payload_config(opts: MissionOptions, terrain_file: Path | None = None) -> PayloadConfig:
    """The demo profile pointed at this run's hub and output directory (and at ``terrain_file``,
    the world's DEM, unless the environment or ``config_overrides`` name another terrain).

    Relative paths of the shipped profile (model, calibration) are taken from the repository,
    so ``sitl run`` works from any directory.
    """
    terrain = {"PAYLOAD_GEO__TERRAIN_FILE": f'"{terrain_file}"'} if terrain_file is not None else {}
    environ = {
        **terrain,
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


def scenario_world(scenario: Scenario) -> World:
    o = scenario.origin
    return World(scenario.world, origin=GeoOrigin(o.lat_deg, o.lon_deg, o.alt_amsl_m))


def hardware_geo(geo: GeoSettings) -> GeoSettings:
    """The camera as built: the profile's intrinsics and design mount WITHOUT the payload's own
    boresight calibration (``boresight_*``, ``exposure_latency_ms``, ``boresight_file``). The
    simulated hardware must not move when the payload is given a calibration (``calibrate
    boresight``), or applying one would rotate the true camera with it and cancel itself."""
    return geo.model_copy(update={"boresight_roll_deg": 0.0, "boresight_pitch_deg": 0.0, "boresight_yaw_deg": 0.0,
                                  "exposure_latency_ms": 0.0, "boresight_file": None})


def build_scene(scenario: Scenario, cfg: PayloadConfig, stub: AutopilotStub, seed: int,
                world: World | None = None) -> TruthRecordingScene:
    """The world of the scenario rendered through the TRUE camera: the camera as built
    (:func:`hardware_geo`) with the scenario's camera errors (misalignment, focal length,
    principal point, latency)."""
    renderer = Renderer(world or scenario_world(scenario), build_camera(hardware_geo(cfg.geo)))
    return TruthRecordingScene(renderer, stub.trajectory, stub.sim_time_from_mono_ns, seed=seed,
                               unix_of_mono_ns=unix_of_mono_ns, errors=scenario.errors)


async def switch_detection_on(gcs: GroundTool, service: PayloadService, timeout_s: float = 60.0) -> bool:
    """Send MAV_CMD_USER_1 (on) like a pilot, repeating (harmless) until the payload has switched."""
    dialect = load_dialect("payload_app")
    deadline = time.monotonic() + timeout_s
    acks = gcs.message_counts["COMMAND_ACK"]
    while time.monotonic() < deadline:
        supervisor = service.cfg.link.supervisor_component_id
        gcs.send(dialect.MAVLink_command_long_message(1, supervisor, MAV_CMD_USER_1, 0, 1, 0, 0, 0, 0, 0, 0))
        await gcs.wait_for("COMMAND_ACK", count=acks + 1, timeout_s=2.0)
        acks = gcs.message_counts["COMMAND_ACK"]
        if service.detector.detection_active():
            print("ground tool: detection switched on (MAV_CMD_USER_1)", flush=True)
            return True
        await asyncio.sleep(1.0)
    return False


def payload_ids(scenario: Scenario, cfg: PayloadConfig) -> Scenario:
    """The scenario with the payload's component ids of the profile (where mission items go)."""
    ap = scenario.autopilot.model_copy(update={
        "payload_component_id": cfg.link.supervisor_component_id,
        "camera_component_id": cfg.control.cameras[0].component_id})
    return scenario.model_copy(update={"autopilot": ap})


async def _progress(service: PayloadService, gcs: GroundTool, every_s: float, t0: float) -> None:
    while True:
        await asyncio.sleep(every_s)
        tracks = len({r.track_id for r in gcs.reports if r.track_id is not None})
        extra = "".join(f" | {line()}" for line in gcs.status_lines)
        print(f"[{time.monotonic() - t0:5.0f} s] {service.status_line()} | ground tool: {len(gcs.reports)} reports, "
              f"{tracks} vehicles{extra}", flush=True)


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
    world = scenario_world(scenario)
    dem = write_dem(world, opts.out_dir / "terrain.tif")
    cfg = payload_config(opts, dem if opts.payload_terrain else None)
    plan_path = opts.mission_path or (scenario.mission_file if opts.use_mission_file else None)
    plan = read_plan(plan_path) if plan_path is not None else None  # PlanError (a ValueError) names line and reason
    scenario = payload_ids(scenario, cfg)
    t0 = time.monotonic()
    errors: list[str] = []
    async with UdpHub(port=opts.hub_port) as hub:
        stub = AutopilotStub(scenario, url=f"udpout:127.0.0.1:{opts.hub_port}", seed=opts.seed,
                             truth_path=opts.out_dir / "autopilot_truth.jsonl",
                             hold_until_mission=plan is not None).start()
        try:
            scene = build_scene(scenario, cfg, stub, opts.seed, world)
            cameras: tuple[Camera, ...] = tuple(synthetic_cameras(scene))
            if wrap_camera is not None:
                cameras = tuple(wrap_camera(c) for c in cameras)
            service = build_service(cfg, cameras=cameras, config_path=opts.config_path)
            async with GroundTool(f"udpout:127.0.0.1:{opts.hub_port}") as gcs, service:
                print(f"payload ready after {time.monotonic() - t0:.1f} s; flying {opts.duration_s:.0f} s", flush=True)
                parts = MissionParts(opts, hub, stub, scene, cameras, service, gcs, time.monotonic())
                t_run_unix_s = time.time()
                start: dict[str, float | None] = {}

                async def pilot() -> None:
                    # the mission client listens before the start gate opens (as the launcher's
                    # pilot does): attached after it, it waited for the autopilot's next 1 Hz
                    # heartbeat, so an in-process flight started up to 1 s later than a deployed one
                    client = None if plan is None else attach(gcs, load_dialect("payload_app"))
                    start["at_sim_s"] = await start_when(gcs, scenario, opts.start_at_sim_s)
                    if client is None:
                        await switch_detection_on(gcs, service)
                    else:  # upload the plan, arm, start; progress joins the ground tool's table
                        await fly_plan(client, plan, say=lambda text: print(text, flush=True))

                # the service runs for the flight's duration after the start the pilot holds for
                hold_s = max(0.0, (opts.start_at_sim_s or 0.0) - stub.sim_time_from_mono_ns(time.monotonic_ns()))
                helpers = [asyncio.create_task(_progress(service, gcs, opts.progress_every_s, t0)),
                           asyncio.create_task(pilot())]
                if script is not None:
                    helpers.append(asyncio.create_task(script(parts)))
                try:
                    await service.run(opts.duration_s + hold_s)
                except Exception as exc:  # reported with the result: the caller decides
                    errors.append(f"service.run: {type(exc).__name__}: {exc}")
                finally:
                    for task in helpers:
                        task.cancel()
                    ended = await asyncio.gather(*helpers, return_exceptions=True)
                    errors += [f"{'pilot' if i == 1 else 'script'}: {type(e).__name__}: {e}"
                               for i, e in enumerate(ended) if i >= 1 and isinstance(e, Exception)
                               and not isinstance(e, asyncio.CancelledError)]
                await asyncio.sleep(0.5)  # the last reports in flight
            gcs.write_geojson(opts.out_dir / "reports.geojson")
            roads = write_roads_geojson(scene.world, opts.out_dir / "roads.geojson")
            gcs.write_map(opts.out_dir / "map.png", roads=roads)
            stats = service.pipeline.stats
            source = service.frames.health()
            t_end_sim_s = stub.sim_time_from_mono_ns(time.monotonic_ns())
            # the synthetic cameras' true exposures (one render shared by the three), as sitl up
            # logs its rig's: the frame-to-pose error of this form too
            write_exposures((TrueExposure(f.t_exposure_mono_ns, dict.fromkeys(("rgb", "thermal", "event"),
                                                                              f.t_trigger_mono_ns))
                             for f in scene.truth_frames), stub.boot_ms_from_mono_ns,
                            opts.out_dir / "exposures.jsonl")
        finally:
            stub.stop()
    write_truth_geojson(scene.truth_frames, opts.out_dir / "truth.geojson")
    write_truth_errors(truth_errors(scenario, scene, stub.errors, scene.truth_frames, t_end_sim_s),
                       opts.out_dir / "truth_errors.json")
    session_db = service.store.db_path
    write_detections_geojson(session_db, opts.out_dir / "detections.geojson")
    metrics = summarize(opts, gcs, stats.latencies_ms or [], source.sets, source.dropped_sets, session_db)
    metrics["detection"] = detection_summary(session_db, t_run_unix_s)
    metrics["mission"] = mission_summary(stub)
    metrics["start"] = start_summary(opts, start.get("at_sim_s"))
    metrics["frame_to_pose_ms"] = frame_to_pose_summary(opts.out_dir / "exposures.jsonl", session_db)
    metrics["pose_at_exposure_deg"] = pose_error_summary(opts.out_dir / "exposures.jsonl",
                                                         opts.out_dir / "autopilot_truth.jsonl", session_db)
    (opts.out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return MissionResult(metrics, parts, session_db, tuple(errors))


def start_summary(opts: MissionOptions, at_sim_s: float | None) -> dict[str, float | None]:
    """``metrics["start"]``: the autopilot sim time (s) at which the pilot started the flight and the
    one asked for (``--start-at``; None: as soon as the payload served)."""
    return {"at_sim_s": None if at_sim_s is None else round(at_sim_s, 3), "requested_sim_s": opts.start_at_sim_s}


def write_roads_geojson(world: World, path: Path) -> Path:
    """The world's street centre lines as GeoJSON LineStrings (the ground tool's map draws them)."""
    features = []
    for edge in world.roads.edges:
        ne = np.asarray(edge.centre_ne_m, dtype=float)
        lat, lon, _ = ned_to_geodetic(np.column_stack([ne, np.zeros(len(ne))]), world.origin)
        features.append({"type": "Feature", "properties": {"width_m": edge.street.width_m},
                         "geometry": {"type": "LineString",
                                      "coordinates": [[float(x), float(y)] for x, y in zip(lon, lat, strict=True)]}})
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}) + "\n")
    return path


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
    intervals = detection_intervals(detection_switches(session_db))
    if intervals:  # truth counts while detection was on (payload_app.track.evaluate, INTERVALS_FILE)
        write_intervals(opts.out_dir / INTERVALS_FILE, [(i.on_unix_s, i.off_unix_s) for i in intervals])
    else:  # never switched on: every visible vehicle counts (and none was reported)
        (opts.out_dir / INTERVALS_FILE).unlink(missing_ok=True)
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


def detection_summary(session_db: Path, t0_unix_s: float) -> list[dict[str, Any]]:
    """Detection-on intervals (seconds since the payload ran) and who switched (flight record)."""
    return [{"on_s": round(i.on_unix_s - t0_unix_s, 2), "on_by": i.on_by,
             "off_s": None if i.off_unix_s is None else round(i.off_unix_s - t0_unix_s, 2), "off_by": i.off_by}
            for i in detection_intervals(detection_switches(session_db))]


def mission_summary(stub: AutopilotStub) -> dict[str, Any]:
    """The flown mission as the autopilot saw it: items reached, payload commands and their ACK delays."""
    runner = stub.missions
    acks = [a.ack_ms for a in runner.actions if a.ack_ms is not None]
    return {
        "items": len(runner.items),
        "items_reached": [seq for _, seq in runner.reached],
        "uploads": [{"items": u.count, "result": u.result.name, "s": round(u.duration_s, 3)}
                    for u in runner.protocol.uploads],
        "payload_commands": [{"seq": a.seq, "command": a.command, "component": a.component_id, "result": a.result,
                              "ack_ms": None if a.ack_ms is None else round(a.ack_ms, 1)} for a in runner.actions],
        "item_to_ack_ms_p95": float(np.percentile(acks, 95)) if acks else None,
    }


def print_summary(metrics: dict[str, Any], out_dir: Path) -> None:
    t = metrics["tracking"]
    lat = metrics["trigger_to_report_latency_ms"]

    def num(v: Any, fmt: str = ".2f") -> str:
        return "n/a" if v is None else format(v, fmt)

    single, tracks, mot = t.get("detections", {}), t.get("reports", {}), t.get("tracking", {})
    coast = t.get("coasting", {})

    def kind(m: dict[str, Any]) -> str:
        return (f"CEP50 {num(m.get('cep50_m'))} m, R95 {num(m.get('r95_m'))} m, "
                f"precision@5m {num(m.get('precision_5m'), '.3f')}, h_acc calibration "
                f"{num(m.get('h_acc_calibration'), '.3f')}, recall {num(m.get('recall_5m'), '.3f')}, "
                f"purity {num(m.get('purity'), '.3f')} ({m.get('n', 0)} of {m.get('reports_total', 0)} scored)")

    print(f"""
SITL mission summary ({metrics['duration_s']:.0f} s, {Path(metrics['scenario']).name})
  vehicles reported        {metrics['vehicles_reported']} ({metrics['reports_received']} reports received)
  geolocation, detections  CEP50 {num(single.get('cep50_m'))} m, R95 {num(single.get('r95_m'))} m
  observed reports         {kind(tracks)}
  coasting reports         {kind(coast)}; share of track reports {num(t.get('coasting_share'), '.3f')}
  visible truth points     {_breakdown_text(t.get('recall_breakdown'), t.get('scored_intervals_unix_s') is not None)}
  tracking                 MOTA {num(mot.get('MOTA'), '.3f')}, IDF1 {num(mot.get('IDF1'), '.3f')}, \
HOTA {num(mot.get('HOTA'), '.3f')}
  trigger-to-report        median {num(lat['median'], '.0f')} ms, p95 {num(lat['p95'], '.0f')} ms
  frame-to-pose error      {_frame_to_pose_text(metrics.get('frame_to_pose_ms'))}
  heading at exposure      {_heading_text(metrics.get('pose_at_exposure_deg'))}
  frame sets               {metrics['frame_sets']} ({metrics['frames_dropped']} dropped)
  detection on             {_detection_text(metrics.get('detection', []))}
  mission                  {_mission_text(metrics.get('mission'))}
  flight started at        {_start_text(metrics.get('start'))}
{_refit_text(metrics.get("inflight_boresight"))}{post_flight_lines(metrics.get("post_flight"))}\
  outputs                  {out_dir}/ (truth.geojson, reports.geojson, map.png, metrics.json, state/)
""")


def _frame_to_pose_text(f2p: dict[str, Any] | None) -> str:
    if not f2p or not f2p.get("n"):
        return "n/a (no true exposure matched)"
    return f"mean {f2p['mean_ms']:+.1f} ms, p95 |error| {f2p['p95_abs_ms']:.2f} ms (negative: pose early)"


def _heading_text(pose: dict[str, Any] | None) -> str:
    """Mean heading error straight / turning right / turning left: a time error splits the turns."""
    if not pose or not pose.get("all", {}).get("n"):
        return "n/a (no true exposure matched)"
    parts = [(name, pose.get(key, {})) for name, key in (("straight", "straight"), ("right turns", "turning_right"),
                                                        ("left turns", "turning_left"))]
    return "error " + ", ".join(f"{name} {p['yaw_deg']['mean']:+.2f} deg" for name, p in parts
                                if p.get("n")) + " (mean; payload minus truth)"


def _start_text(start: dict[str, Any] | None) -> str:
    if not start or start.get("at_sim_s") is None:
        return "n/a (no time-stamped autopilot message)"
    asked = start.get("requested_sim_s")
    return f"sim time {start['at_sim_s']:.2f} s" + ("" if asked is None else f" (--start-at {asked:g})")


def _refit_text(refits: list[dict[str, Any]] | None) -> str:
    """The in-flight boresight refits (``geo.inflight_refit_s``) in one summary line ('' when off)."""
    if not refits:
        return ""
    applied = [r for r in refits if r["applied"]]
    if not applied:
        return f"  in-flight refits         {len(refits)}, none applied ({refits[-1]['reason']})\n"
    last = applied[-1]["applied"]
    first_s = applied[0]["t_s"]
    return (f"  in-flight refits         {len(refits)}, {len(applied)} applied (the first {first_s:.0f} s after the "
            f"payload started); last roll {last['boresight_roll_deg']:+.2f} pitch {last['boresight_pitch_deg']:+.2f} "
            f"yaw {last['boresight_yaw_deg']:+.2f} deg, latency {last['exposure_latency_ms']:+.0f} ms\n")


def _breakdown_text(counts: dict[str, int] | None, while_on: bool = True) -> str:
    """``evaluate.recall_breakdown`` counts in one line (``while_on``: truth restricted to detection-on)."""
    if not counts:
        return "n/a"
    return f"{counts['total']}{' while detection was on' if while_on else ''}: " + ", ".join(
        f"{name.replace('_', ' ')} {counts[name]}" for name in RECALL_CAUSES)


def _detection_text(intervals: list[dict[str, Any]]) -> str:
    if not intervals:
        return "never"
    parts = [f"{i['on_s']:.1f}-{'end' if i['off_s'] is None else format(i['off_s'], '.1f')} s (on by {i['on_by']}"
             + (f", off by {i['off_by']})" if i["off_by"] else ")") for i in intervals]
    return "; ".join(parts)


def _mission_text(mission: dict[str, Any] | None) -> str:
    if not mission or not mission["items"]:
        return "scripted survey (no plan)"
    p95 = mission["item_to_ack_ms_p95"]
    return (f"{mission['items']} items, {len(mission['items_reached'])} reached, "
            f"{len(mission['payload_commands'])} payload commands (item to ACK p95 "
            f"{'n/a' if p95 is None else format(p95, '.0f')} ms)")
