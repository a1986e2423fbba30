"""The FrameSource over the real SITL world cameras (sitl.world.live): a small world, a few sets."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from typing import cast

import numpy as np
import pytest

from payload_app.geo.camera import CameraIntrinsics, CameraModel, CameraMount
from payload_app.sensors.agc import ThermalAgc
from payload_app.sensors.assemble import Assembler
from payload_app.sensors.calibration import load_calibration
from payload_app.sensors.camera import Camera
from payload_app.sensors.settings import CaptureSettings, TriggerSettings
from payload_app.sensors.source import FrameSource
from payload_app.sensors.trigger import TriggerScheduler
from payload_app.types import Modality
from sitl.world import live

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_frame_source_over_the_synthetic_world() -> None:
    from sitl.autopilot.trajectory import Trajectory
    from sitl.scenario import MissionSettings, Scenario, SurveySettings
    from sitl.world.renderer import Renderer
    from sitl.world.settings import TrafficSettings, WorldSettings
    from sitl.world.world import World

    survey = SurveySettings(centre_north_m=0.0, centre_east_m=0.0, length_m=120.0, width_m=0.0, alt_agl_m=80.0)
    scenario = Scenario(
        world=WorldSettings(seed=2, size_m=300.0, traffic=TrafficSettings(moving=10, parked=10, horizon_s=60.0)),
        mission=MissionSettings(start_alt_agl_m=80.0, takeoff_alt_agl_m=80.0, survey=survey),
    )
    camera = CameraModel(CameraIntrinsics.from_hfov(60.0), CameraMount(pitch_deg=-90.0))
    t0_ns = time.monotonic_ns()
    scene = live.SyntheticScene(Renderer(World(scenario.world), camera), Trajectory(scenario),
                                lambda t_ns: 20.0 + (t_ns - t0_ns) / 1e9)  # fmt: skip
    cameras = [cast(Camera, c) for c in live.synthetic_cameras(scene)]
    rig = load_calibration(REPO / "config/calibration/sitl.toml")

    async def main() -> None:
        trigger = TriggerScheduler(TriggerSettings(rate_hz=2.0))
        source = FrameSource(cameras, trigger, Assembler(rig, ThermalAgc()), CaptureSettings(frame_timeout_ms=3000))
        async with source:
            sets = [await asyncio.wait_for(source.__anext__(), 20.0) for _ in range(3)]
        assert all(fs.modalities == Modality.ALL for fs in sets), [fs.modalities for fs in sets]
        img = sets[-1].image
        assert img.shape == (301, 391, 5) and img[..., :3].std() > 5 and img[..., 3].std() > 5
        assert abs(float(np.median(img[..., 4])) - 128) <= 2  # event channel: mostly "no change"
        assert scene.renders == 3  # one render per trigger shared by the three cameras

    asyncio.run(main())
