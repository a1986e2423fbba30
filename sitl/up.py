"""``payload-app sitl up``: the simulated vehicle side as its own process.

It runs the autopilot stub flying the scenario, the synthetic world and the simulated camera
rig serving RFP/1 (:mod:`sitl.cameras.rig`) on ``127.0.0.1:--camera-port`` (RGB), ``+1``
(thermal, Y16) and ``+2`` (event, EVT 3.0), and by default the UDP hub on 127.0.0.1:14550.
``--autopilot-url`` connects the stub to an existing router endpoint instead (no hub). The
payload is a separate process (``payload-app run --config config/sitl.toml``).

The truth files are those of the in-process ``sitl run`` (:mod:`sitl.mission`, written by the
same functions of :mod:`sitl.run_truth`, :mod:`sitl.world.dem` and :mod:`sitl.mission`). Before
the ready line it writes into ``--out`` ``terrain.tif`` (the world's DEM, for the payload's
``geo.terrain_file``) and ``roads.geojson`` (the street centre lines). At the end (``--duration``,
SIGTERM or SIGINT): ``truth.geojson`` (every vehicle near each exposure's footprint, with
``visible``), ``truth_errors.json`` (the error budget as realised), ``autopilot_truth.jsonl`` (the
stub's true state), ``exposures.jsonl`` (each shared exposure: host-clock time, true
``t_boot_ms``, the trigger tags of the cameras that took it) and ``sitl_up.json`` (counts,
``mission``: the flown mission as the stub saw it, :func:`sitl.mission.mission_summary`, and the
process's CPU seconds, in all and per thread).

One difference from the in-process run: the scenario's exposure latency and jitter
(``errors.exposure_latency_ms`` / ``exposure_jitter_ms``, the delay of a USB/CSI camera's exposure
after the driver's trigger stamp) are switched off, because an RFP/1 camera stamps its own exposure;
``truth_errors.json`` records them as configured and the realised latencies as zero.

``--wait-for-mission`` holds the vehicle where it starts until a ground station uploads and starts
a mission (``sitl run`` passes it when it flies a plan); without it the stub flies the scripted
survey, and a mission any ground station uploads and starts takes over.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

    from payload_app.sensors.events import EventArrays

DEFAULT_CAMERA_PORT = 5600
READY_LINE = "sitl up: ready"


def run_up(args: argparse.Namespace) -> int:
    from payload_app.config import ConfigError, load_config
    from payload_app.stage_timing import thread_cpu_s
    from sitl.autopilot.stub import AutopilotStub
    from sitl.cameras.rig import CameraRig
    from sitl.cameras.timing import TrueExposure, write_exposures
    from sitl.hub import UdpHub
    from sitl.mission import build_scene, mission_summary, payload_ids, scenario_world, write_roads_geojson
    from sitl.run_truth import truth_errors, write_truth_errors, write_truth_geojson
    from sitl.scenario import ScenarioError, load_scenario
    from sitl.world.dem import write_dem

    try:
        scenario = load_scenario(args.scenario)
        cfg = load_config(args.config)
    except (ScenarioError, ConfigError) as exc:
        print(f"sitl up: {exc}", file=sys.stderr)
        return 2
    # An RFP/1 camera stamps its own exposure: the error budget's "exposure after the driver's
    # trigger stamp" (a USB/CSI camera's) does not apply; the rig stamps the rendered instant.
    configured = scenario
    scenario = payload_ids(scenario, cfg).model_copy(update={"errors": scenario.errors.model_copy(
        update={"exposure_latency_ms": 0.0, "exposure_jitter_ms": 0.0})})
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    world = scenario_world(scenario)
    write_dem(world, out / "terrain.tif")
    write_roads_geojson(world, out / "roads.geojson")
    hold = bool(args.wait_for_mission)
    # The renderer holds the GIL for long stretches; the cameras' clock answers must not wait for
    # it (a real camera answers in firmware): hand the GIL over every 0.5 ms instead of 5 ms.
    sys.setswitchinterval(0.0005)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    hub = None
    url = args.autopilot_url
    try:
        if url is None:
            hub = UdpHub("127.0.0.1", args.port, routing=args.routing).start()
            url = f"udpout:127.0.0.1:{hub.port}"
        stub = AutopilotStub(scenario, url=url, seed=args.seed, truth_path=out / "autopilot_truth.jsonl",
                             hold_until_mission=hold)
    except (OSError, ValueError) as exc:
        print(f"sitl up: cannot start: {exc}", file=sys.stderr)
        if hub is not None:
            hub.stop()
        return 1
    duration = args.duration or scenario.duration_s or stub.trajectory.duration_s
    stub.start()
    scene = build_scene(scenario, cfg, stub, args.seed, world)
    latency_ns = round(scene.settings.latency_ms * 1e6)

    def render(t_exposure_mono_ns: int) -> tuple[np.ndarray, np.ndarray, EventArrays]:
        frame = scene.frame_for(t_exposure_mono_ns - latency_ns)  # the scene adds its latency back
        return frame.rgb, frame.thermal_counts, frame.events_about_exposure()

    ports = {"rgb": args.camera_port, "thermal": args.camera_port + 1, "event": args.camera_port + 2}
    dvs = scene.renderer.settings.events
    shape_hw = (cfg.geo.height_px, cfg.geo.width_px)
    # the event camera streams the simulated DVS's events of its window, and between windows
    # background activity at the sensor's own daylight rate
    rig = CameraRig(render, shape_hw=shape_hw, latency_ms=scene.settings.latency_ms,
                    seed=args.seed, event_window_ms=dvs.window_s * 1000.0,
                    background_hz=dvs.noise_rate_hz * shape_hw[0] * shape_hw[1],
                    ports=ports if args.camera_port else None, render_ahead=args.render_ahead,
                    world_revision=lambda: stub.trajectory.revision,
                    discard=lambda t_exposure_mono_ns: scene.forget(t_exposure_mono_ns - latency_ns))
    try:
        rig.start()
    except OSError as exc:
        print(f"sitl up: cannot listen for the cameras on {ports}: {exc}", file=sys.stderr)
        stub.stop()
        if hub is not None:
            hub.stop()
        return 1
    print(f"sitl up: scenario {scenario.name!r}, autopilot on {url}"
          + (f" (hub udp 127.0.0.1:{hub.port})" if hub else "")
          + f", cameras {rig.urls}, {duration:.0f} s"
          + (" (holding for a mission upload)" if hold else ""), flush=True)
    print(READY_LINE, flush=True)
    t0 = time.monotonic()
    try:
        next_status = t0 + args.status_every
        while not stop.wait(timeout=max(0.0, min(next_status, t0 + duration) - time.monotonic())):
            if time.monotonic() >= t0 + duration:
                break
            if time.monotonic() >= next_status:
                print(f"sitl up: t={time.monotonic() - t0:5.0f} s exposures={len(rig.exposures)} "
                      f"renders={rig.renders} (edges and their render ahead: {rig.ahead_edges})", flush=True)
                next_status += args.status_every
    finally:
        cpu = {"process_cpu_s": round(time.process_time(), 2), "thread_cpu_s": thread_cpu_s()}  # threads still live
        rig.stop()
        n = write_exposures((TrueExposure(e.t_exposure_mono_ns, e.tags) for e in list(rig.exposures)),
                            stub.boot_ms_from_mono_ns, out / "exposures.jsonl")
        t_end_sim_s = stub.sim_time_from_mono_ns(time.monotonic_ns())
        stub.stop()
        if hub is not None:
            hub.stop()
        write_truth_geojson(scene.truth_frames, out / "truth.geojson")
        doc = truth_errors(scenario, scene, stub.errors, scene.truth_frames, t_end_sim_s)
        doc["configured"] = configured.errors.model_dump(mode="json")  # as the scenario file says
        write_truth_errors(doc, out / "truth_errors.json")
        (out / "sitl_up.json").write_text(json.dumps({"exposures": n, "renders": rig.renders,
                                                      "render_ahead": {"on": rig.render_ahead,
                                                                       "edges": rig.ahead_edges},
                                                      "duration_s": time.monotonic() - t0,
                                                      "mission": mission_summary(stub)} | cpu) + "\n")
        print(f"sitl up: stopped after {time.monotonic() - t0:.0f} s; {n} exposures; truth in {out}", flush=True)
    return 0


def add_up_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from sitl.paths import DEFAULT_CONFIG, DEFAULT_SCENARIO

    p = sub.add_parser("up", help="the simulated vehicle side alone: hub, autopilot stub, world, network cameras")
    p.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO, help="scenario TOML (default: the demo's)")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG,
                   help="payload profile whose [geo] camera the world renders through (default config/sitl.toml)")
    p.add_argument("--duration", type=float, default=None, help="seconds (default: the scenario's)")
    p.add_argument("--out", type=Path, required=True, help="directory for truth.geojson and the other truth files")
    p.add_argument("--seed", type=int, default=0, help="world, noise and fault seed")
    p.add_argument("--port", type=int, default=14550, help="hub UDP port on 127.0.0.1 (default 14550)")
    p.add_argument("--autopilot-url", default=None,
                   help="connect the stub to this router endpoint (e.g. udpout:127.0.0.1:14551) instead of a hub")
    p.add_argument("--routing", choices=("copy", "targeted"), default="copy",
                   help="hub delivery: copy every datagram to every peer, or targeted like mavlink-router")
    p.add_argument("--camera-port", type=int, default=DEFAULT_CAMERA_PORT,
                   help="TCP port of the RGB camera; thermal +1, event +2 (0: any free ports)")
    p.add_argument("--wait-for-mission", action="store_true",
                   help="hold where the scenario starts until a ground station uploads and starts a mission "
                        "(default: fly the scripted survey; an uploaded mission takes over when started)")
    p.add_argument("--status-every", type=float, default=10.0, help="status line period (s)")
    p.add_argument("--render-ahead", action=argparse.BooleanOptionalAction, default=True,
                   help="render the next periodic trigger's exposure before it comes, so frames leave the "
                        "cameras a readout after the exposure rather than a render after the trigger (default on)")
    p.set_defaults(handler=run_up)
