"""``payload-app sitl run``: the mission as separate processes, as on the aircraft.

1. the simulated vehicle side, ``payload-app sitl up`` (hub, stub, world, RFP/1 cameras);
2. the payload, ``payload-app run --config PROFILE`` (the production command and profile, pointed
   at this run's hub port, camera ports and output directory by ``PAYLOAD_*`` overrides);
3. the ground tool, in this process: it receives the reports, and pilots run beside it
   (:data:`Pilot`). As in the in-process run, the pilot flies the scenario's plan
   (``mission_file``, or ``MissionOptions.mission_path``; :class:`PlanPilot` uploads and starts it
   with :mod:`payload_app.missions.upload`, and ``sitl up`` holds the vehicle until then) or, for
   a scripted scenario, :func:`switch_detection_on` sends MAV_CMD_USER_1.

The payload is pointed at the world's DEM that ``sitl up`` writes (``DIR/terrain.tif``) unless
``MissionOptions.payload_terrain`` is False. When the flight ends the payload and the sim get
SIGTERM (both stop cleanly and write their files); then the outputs and the summary are those of
the in-process mission (:mod:`sitl.mission`: ``metrics.json`` with ``detection`` and ``mission``,
``map.png`` over ``roads.geojson``, ``track_eval.png``, the GeoJSONs) plus the frame-to-pose time
error (:mod:`sitl.cameras.timing`) and the processes' logs (``sitl_up.log``, ``payload.log``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from payload_app.mavlink.dialect import load_dialect
from payload_app.missions.plan_file import Plan, read_plan
from payload_app.missions.upload import attach, fly_plan
from payload_app.report.gcs import GroundTool
from sitl.cameras.timing import frame_to_pose_summary
from sitl.mission import (
    REPO_ROOT,
    MissionOptions,
    detection_summary,
    start_summary,
    summarize,
    write_detections_geojson,
)
from sitl.pose_error import pose_error_summary
from sitl.scenario import load_scenario
from sitl.start_gate import start_when
from sitl.up import READY_LINE

MAV_CMD_USER_1 = 31010
Pilot = Callable[["LaunchedMission"], Coroutine[Any, Any, None]]
"""Runs beside the flight with the ground tool (commands, mission upload); cancelled at the end."""


@dataclass
class LaunchedMission:
    """The running processes and the ground tool, for pilots."""

    opts: MissionOptions
    gcs: GroundTool
    sim: subprocess.Popen[str]
    payload: subprocess.Popen[str]
    camera_port: int
    detection_on: asyncio.Event
    """Set by :func:`switch_detection_on` once the payload accepted MAV_CMD_USER_1."""
    started: asyncio.Event
    """Set by the default pilots when the flight proper begins (detection on, or the plan started):
    the flight's ``duration_s`` is timed from then."""
    payload_log: Path | None = None
    t_ready_unix_s: float | None = None
    """When the payload was first seen ready (UNIX s; the detection summary's zero, as in-process)."""
    t_start_sim_s: float | None = None
    """The autopilot's sim time (s) when the pilot started the flight (:func:`hold_start`)."""


PAYLOAD_READY = "payload ready"
"""What ``payload-app run`` logs once its model is loaded and it serves."""


async def wait_payload_ready(m: LaunchedMission, timeout_s: float) -> bool:
    """Wait until the payload process logged :data:`PAYLOAD_READY` (False: it exited or timed out)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and m.payload.poll() is None:
        if m.t_ready_unix_s is not None or (
                m.payload_log is not None and PAYLOAD_READY in m.payload_log.read_text(errors="replace")):
            if m.t_ready_unix_s is None:
                m.t_ready_unix_s = time.time()
            return True
        await asyncio.sleep(0.5)
    return False


async def hold_start(m: LaunchedMission) -> None:
    """What a default pilot does once the payload serves, before it starts the flight: wait for the
    autopilot's sim clock to reach ``opts.start_at_sim_s`` (:mod:`sitl.start_gate`), noting when it started."""
    m.t_start_sim_s = await start_when(m.gcs, load_scenario(m.opts.scenario_path), m.opts.start_at_sim_s)


def payload_environ(opts: MissionOptions, camera_port: int) -> dict[str, str]:
    """``PAYLOAD_*`` overrides pointing the shipped profile at this run (paths from the repository),
    and at the world's DEM ``DIR/terrain.tif`` (written by ``sitl up``) when ``opts.payload_terrain``
    unless the environment or ``config_overrides`` name another terrain (as :func:`sitl.mission.payload_config`)."""
    env = {
        **os.environ,
        "PAYLOAD_LINK__URL": f"udpout:127.0.0.1:{opts.hub_port}",
        "PAYLOAD_SERVICE__STATE_DIR": f'"{opts.out_dir / "state"}"',
        "PAYLOAD_SENSORS__NETWORK__RGB_URL": f'"tcp:127.0.0.1:{camera_port}"',
        "PAYLOAD_SENSORS__NETWORK__THERMAL_URL": f'"tcp:127.0.0.1:{camera_port + 1}"',
        "PAYLOAD_SENSORS__NETWORK__EVENT_URL": f'"tcp:127.0.0.1:{camera_port + 2}"',
        **opts.config_overrides,
    }
    if opts.payload_terrain and "PAYLOAD_GEO__TERRAIN_FILE" not in env:  # written by sitl up before it is ready
        env["PAYLOAD_GEO__TERRAIN_FILE"] = f'"{opts.out_dir / "terrain.tif"}"'
    for key, rel in (("PAYLOAD_DETECTOR__CHECKPOINT", "config/models/sitl_detector.pt"),
                     ("PAYLOAD_SENSORS__CALIBRATION_FILE", "config/calibration/sitl.toml")):
        if key not in env and not Path(rel).exists():
            env[key] = f'"{REPO_ROOT / rel}"'
    return env


def _command(*args: str) -> list[str]:
    return [sys.executable, "-m", "payload_app", *args]


def sim_command(opts: MissionOptions, camera_port: int, *, duration_s: float, flies_plan: bool) -> list[str]:
    """The ``payload-app sitl up`` command line of a launched mission."""
    return _command("sitl", "up", "--scenario", str(opts.scenario_path), "--config", str(opts.config_path),
                    "--duration", str(duration_s), "--out", str(opts.out_dir), "--seed", str(opts.seed),
                    "--port", str(opts.hub_port), "--camera-port", str(camera_port),
                    *(["--wait-for-mission"] if flies_plan else []),
                    *([] if opts.render_ahead else ["--no-render-ahead"]))


async def _wait_line(proc: subprocess.Popen[str], line: str, timeout_s: float, log: Path) -> bool:
    """Copy ``proc``'s stdout to ``log`` until ``line`` appears (True) or it exits / times out."""
    deadline = time.monotonic() + timeout_s
    assert proc.stdout is not None
    with log.open("a") as f:
        while time.monotonic() < deadline:
            text = await asyncio.to_thread(proc.stdout.readline)
            if not text:
                return False
            f.write(text)
            if text.strip() == line:
                return True
    return False


def _drain(proc: subprocess.Popen[str], log: Path) -> None:
    assert proc.stdout is not None
    with log.open("a") as f:
        for text in proc.stdout:
            f.write(text)


def command_ack_accepted(port: int, supervisor_id: int, timeout_s: float) -> bool:
    """Send MAV_CMD_USER_1 (detection on) to the payload's supervisor from a pymavlink ground
    station until ACCEPTED."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=195,
                                      dialect="common")
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            conn.mav.heartbeat_send(6, 8, 0, 0, 4)  # GCS, invalid autopilot, active
            conn.mav.command_long_send(1, supervisor_id, MAV_CMD_USER_1, 0, 1, 0, 0, 0, 0, 0, 0)
            until = time.monotonic() + 2.0
            while time.monotonic() < until:
                ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
                if ack is not None and ack.command == MAV_CMD_USER_1 and ack.get_srcComponent() == supervisor_id:
                    if ack.result == 0:
                        return True
                    time.sleep(1.0)  # IN_PROGRESS / TEMPORARILY_REJECTED while warming: ask again in a second
                    break
        return False
    finally:
        conn.close()


async def switch_detection_on(m: LaunchedMission) -> None:
    from payload_app.config import load_config

    supervisor_id = load_config(m.opts.config_path).link.supervisor_component_id
    # as the in-process run's pilot: once the payload serves (it would answer IN_PROGRESS while its
    # model loads), so the detection summary's intervals start at the same zero
    await wait_payload_ready(m, 180.0)
    await hold_start(m)
    if await asyncio.to_thread(command_ack_accepted, m.opts.hub_port, supervisor_id, 180.0):
        print("ground tool: detection switched on (MAV_CMD_USER_1)", flush=True)
        m.detection_on.set()
        m.started.set()
    else:
        print("ground tool: MAV_CMD_USER_1 was never accepted", flush=True)


@dataclass(frozen=True)
class PlanPilot:
    """The pilot with a plan: once the payload serves, upload ``plan``, arm and start it
    (:func:`payload_app.missions.upload.fly_plan`); mission progress joins the ground tool's lines."""

    plan: Plan
    ready_timeout_s: float = 180.0

    async def __call__(self, m: LaunchedMission) -> None:
        client = attach(m.gcs, load_dialect("payload_app"))
        if not await wait_payload_ready(m, self.ready_timeout_s):
            print("ground tool: the payload never came up; mission not uploaded", flush=True)
            return
        await hold_start(m)
        await fly_plan(client, self.plan, say=lambda text: print(text, flush=True))
        m.started.set()


def default_pilots(opts: MissionOptions) -> tuple[Pilot, ...]:
    """What the in-process run's pilot does: fly the plan (``opts.mission_path`` or the scenario's
    ``mission_file``), else switch detection on. Raises PlanError (line and reason) for a bad plan."""
    scenario = load_scenario(opts.scenario_path)
    plan_path = opts.mission_path or (scenario.mission_file if opts.use_mission_file else None)
    return (switch_detection_on,) if plan_path is None else (PlanPilot(read_plan(plan_path)),)


def _terminate(proc: subprocess.Popen[str], timeout_s: float) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


async def launch(opts: MissionOptions, *, camera_port: int = 5600, pilots: Sequence[Pilot] | None = None,
                 start_timeout_s: float = 180.0) -> dict[str, Any]:
    """Fly ``opts`` as separate processes (see the module doc); returns the metrics (also metrics.json).

    ``pilots`` None: :func:`default_pilots`, and the flight is timed from when they started it."""
    timed_from_start = pilots is None
    if pilots is None:
        pilots = default_pilots(opts)
    flies_plan = any(isinstance(p, PlanPilot) for p in pilots)
    out = opts.out_dir
    out.mkdir(parents=True, exist_ok=True)
    sim_log, payload_log = out / "sitl_up.log", out / "payload.log"
    for log in (sim_log, payload_log):
        log.write_text("")
    start_timeout_s += opts.start_at_sim_s or 0.0  # the pilot holds the start until then
    margin_s = start_timeout_s + 30.0  # the sim outlives the flight; it is stopped with SIGTERM
    sim = subprocess.Popen(sim_command(opts, camera_port, duration_s=opts.duration_s + margin_s, flies_plan=flies_plan),
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    payload: subprocess.Popen[str] | None = None
    errors: list[str] = []
    t0 = time.monotonic()
    try:
        if not await _wait_line(sim, READY_LINE, start_timeout_s, sim_log):
            raise RuntimeError(f"sitl up did not start (see {sim_log})")
        sim_drain = asyncio.create_task(asyncio.to_thread(_drain, sim, sim_log))
        payload = subprocess.Popen(_command("run", "--config", str(opts.config_path)),
                                   env=payload_environ(opts, camera_port), stdout=payload_log.open("a"),
                                   stderr=subprocess.STDOUT, text=True)
        async with GroundTool(f"udpout:127.0.0.1:{opts.hub_port}") as gcs:
            mission = LaunchedMission(opts, gcs, sim, payload, camera_port, asyncio.Event(), asyncio.Event(),
                                      payload_log)
            ready = asyncio.create_task(wait_payload_ready(mission, start_timeout_s))
            tasks = [asyncio.create_task(p(mission)) for p in pilots]
            # the flight is timed from detection on / the plan's start (the payload loads its model
            # first), or from now for pilots of the caller's
            if timed_from_start:
                started = asyncio.create_task(mission.started.wait())
                await asyncio.wait([started, *tasks], timeout=start_timeout_s, return_when=asyncio.FIRST_COMPLETED)
                started.cancel()
                if not mission.started.is_set():
                    errors.append("the plan was never started" if flies_plan else "detection was never switched on")
            ready.cancel()
            t_run_unix_s = mission.t_ready_unix_s or time.time()
            print(f"payload up after {time.monotonic() - t0:.1f} s; flying {opts.duration_s:.0f} s", flush=True)
            t_end = time.monotonic() + opts.duration_s
            while time.monotonic() < t_end and payload.poll() is None:
                await asyncio.sleep(min(opts.progress_every_s, max(0.0, t_end - time.monotonic())))
                tracks = len({r.track_id for r in gcs.reports if r.track_id is not None})
                extra = "".join(f" | {line()}" for line in gcs.status_lines)
                print(f"[{time.monotonic() - t0:5.0f} s] ground tool: {len(gcs.reports)} reports, "
                      f"{tracks} vehicles{extra}", flush=True)
            if payload.poll() is not None:
                errors.append(f"payload exited early with status {payload.returncode} (see {payload_log})")
            for task in tasks:
                task.cancel()
            for i, task in enumerate(tasks):
                try:
                    await task
                except asyncio.CancelledError:
                    pass
                except Exception as exc:  # reported with the metrics, as the in-process run does
                    errors.append(f"pilot {i}: {type(exc).__name__}: {exc}")
            rc = await asyncio.to_thread(_terminate, payload, 30.0)
            if rc not in (0, -signal.SIGTERM):
                errors.append(f"payload stopped with status {rc} (see {payload_log})")
            await asyncio.sleep(0.5)
            gcs.write_geojson(out / "reports.geojson")
            roads = out / "roads.geojson"
            gcs.write_map(out / "map.png", roads=roads if roads.exists() else None)
    finally:
        if payload is not None and payload.poll() is None:
            await asyncio.to_thread(_terminate, payload, 10.0)
        await asyncio.to_thread(_terminate, sim, 30.0)
    with contextlib.suppress(Exception):
        await sim_drain
    sessions = sorted((out / "state" / "sessions").glob("*/record.sqlite"), key=lambda p: p.stat().st_mtime)
    if not sessions:
        raise RuntimeError(f"the payload wrote no flight record (see {payload_log})")
    session_db = sessions[-1]
    manifest = json.loads((session_db.parent / "manifest.json").read_text())
    write_detections_geojson(session_db, out / "detections.geojson")
    frames = manifest.get("frames", {})
    latency = manifest.get("latency_ms", {})
    metrics = summarize(opts, gcs, [], int(frames.get("sets", 0)), int(frames.get("dropped", 0)), session_db)
    metrics["trigger_to_report_latency_ms"] = {"median": latency.get("median"), "p95": latency.get("p95")}
    # the payload's own numbers: its detector's inference times and where each frame set's time went
    for key in ("detector", "stages_ms", "process_cpu_s", "thread_cpu_s", "gc_pauses_ms", "inflight_boresight"):
        metrics[key] = manifest.get(key)
    metrics["detection"] = detection_summary(session_db, t_run_unix_s)
    sim_doc = json.loads((out / "sitl_up.json").read_text()) if (out / "sitl_up.json").exists() else {}
    metrics["mission"] = sim_doc.get("mission")
    metrics["start"] = start_summary(opts, mission.t_start_sim_s)
    metrics["render_ahead"] = sim_doc.get("render_ahead")
    metrics["sim_cpu_s"] = {"process": sim_doc.get("process_cpu_s"), "threads": sim_doc.get("thread_cpu_s")}
    metrics["frame_to_pose_ms"] = frame_to_pose_summary(out / "exposures.jsonl", session_db)
    metrics["pose_at_exposure_deg"] = pose_error_summary(out / "exposures.jsonl", out / "autopilot_truth.jsonl",
                                                         session_db)
    metrics["processes"] = {"sim": "payload-app sitl up", "payload": f"payload-app run --config {opts.config_path}"}
    metrics["errors"] = errors
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics
