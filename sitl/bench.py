"""Benchmarks that need the simulator, registered as ``payload-app bench`` targets through the
``payload_app.benches`` entry-point group (see ``pyproject.toml``):

* ``mavlink``: the product's link bench (:func:`payload_app.mavlink.bench.run`) plus time sync
  against the simulated autopilot clock.
* ``sensors``: the product's sensor bench (:func:`payload_app.sensors.bench.run`) plus the
  sustained rate with the SITL world cameras (``sitl.world.live``, scenario
  ``config/scenarios/defaults.toml``).
* ``pipeline``: the payload as deployed (``sitl up`` and ``payload-app run`` as separate
  processes) flying the demo mission, quiet and with a CPU-bound process pinned to one core
  (:mod:`sitl.bench_deployed`): sustained frame-set rate, drops, trigger-to-report latency
  (median, p95) against the detector's own median, the per-stage breakdown and the payload
  process's CPU seconds.
* ``world`` lives beside what it measures (:mod:`sitl.world.bench`).
"""

from __future__ import annotations

import time
from typing import Any, cast

from payload_app.sensors.camera import Camera
from sitl.paths import REPO_ROOT

SCENARIO = REPO_ROOT / "config/scenarios/defaults.toml"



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
    """``payload-app bench pipeline``: the deployed pipeline quiet and with a one-core CPU hog
    (:func:`sitl.bench_deployed.pipeline`, shared with ``payload-app sitl bench``)."""
    from sitl.bench_deployed import pipeline as deployed_pipeline

    return deployed_pipeline(quick)
