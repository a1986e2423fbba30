"""Benchmarks that need the simulator, registered as ``payload-app bench`` targets through the
``payload_app.benches`` entry-point group (see ``pyproject.toml``):

* ``mavlink``: the product's link bench (:func:`payload_app.mavlink.bench.run`) plus time sync
  against the simulated autopilot clock.
* ``sensors``: the product's sensor bench (:func:`payload_app.sensors.bench.run`) plus the
  sustained rate with the SITL world cameras (``sitl.world.live``, scenario
  ``config/scenarios/defaults.toml``).
* ``pipeline``: the whole payload under SITL. Flies the demo mission (:func:`sitl.mission.fly`)
  with the detector at its fastest CPU configuration and reports trigger-to-report latency
  (median, p95; trigger instant to the tracks handed to the MAVLink reporter), the sustained
  frame-set rate, the process's CPU share (of all cores) and its peak RSS. Everything (world
  renderer, stub, ground tool) runs in the measured process, so CPU and RSS are upper bounds
  for the payload alone.
* ``world`` lives beside what it measures (:mod:`sitl.world.bench`).
"""

from __future__ import annotations

import asyncio
import os
import resource
import socket
import tempfile
import time
from pathlib import Path
from typing import Any, cast

from payload_app.sensors.camera import Camera
from sitl.paths import REPO_ROOT

SCENARIO = REPO_ROOT / "config/scenarios/defaults.toml"

FASTEST_CPU_DETECTOR = {
    "PAYLOAD_DETECTOR__PROPOSALS": "50",
    "PAYLOAD_DETECTOR__PRE_NMS_PROPOSALS": "200",
}
"""Runtime overrides: fewer RPN proposals (vehicles per frame are far fewer than 50)."""


def world_cameras() -> list[Camera]:
    """The three SITL world cameras along the default scenario's trajectory (nadir, 60 deg HFOV)."""
    from payload_app.geo.camera import CameraIntrinsics, CameraModel, CameraMount
    from sitl.autopilot.trajectory import Trajectory
    from sitl.scenario import load_scenario
    from sitl.world.live import SyntheticScene, synthetic_cameras
    from sitl.world.renderer import Renderer
    from sitl.world.world import World

    scenario = load_scenario(SCENARIO)
    camera = CameraModel(CameraIntrinsics.from_hfov(60.0), CameraMount(pitch_deg=-90.0))
    t0_ns = time.monotonic_ns()
    scene = SyntheticScene(Renderer(World(scenario.world), camera), Trajectory(scenario),
                           lambda t_ns: 20.0 + (t_ns - t0_ns) / 1e9)  # fmt: skip
    # cast: SyntheticCamera.modality is inferred as a Literal subset of Modality (structurally fine)
    return [cast(Camera, c) for c in synthetic_cameras(scene)]


def mavlink(quick: bool) -> dict[str, Any]:
    """``payload-app bench mavlink``: the product's link numbers plus time sync against the
    simulated autopilot clock (:class:`sitl.clock_peer.SimulatedClockPeer`)."""
    from payload_app.mavlink.bench import run
    from sitl.clock_peer import SimulatedClockPeer

    return run(quick, clock_peer=SimulatedClockPeer)


def sensors(quick: bool) -> dict[str, Any]:
    """``payload-app bench sensors``: the product's sensor numbers plus the world cameras."""
    from payload_app.sensors.bench import run

    return run(quick, world_cameras=world_cameras)


def pipeline(quick: bool) -> dict[str, Any]:
    """``payload-app bench pipeline``: see the module doc."""
    from sitl.mission import MissionOptions, fly

    duration_s = 30.0 if quick else 90.0
    with tempfile.TemporaryDirectory(prefix="bench-pipeline-") as tmp:
        cpu0 = time.process_time()
        t0 = time.monotonic()
        opts = MissionOptions(out_dir=Path(tmp), duration_s=duration_s, hub_port=_free_port(),
                              config_overrides=FASTEST_CPU_DETECTOR, progress_every_s=10.0,
                              use_mission_file=False)
        metrics = asyncio.run(fly(opts)).metrics
        wall_s = time.monotonic() - t0
        cpu_s = time.process_time() - cpu0
    peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {
        "duration_s": duration_s,
        "trigger_to_report_latency_ms": metrics["trigger_to_report_latency_ms"],
        "frame_sets": metrics["frame_sets"],
        "frame_set_rate_hz": metrics["frame_sets"] / duration_s,
        "frames_dropped": metrics["frames_dropped"],
        "cpu_share_of_all_cores": cpu_s / wall_s / (os.cpu_count() or 1),
        "peak_rss_mb": peak_rss_mb,
        "vehicles_reported": metrics["vehicles_reported"],
        "detector_overrides": FASTEST_CPU_DETECTOR,
    }


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
