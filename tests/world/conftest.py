"""Small worlds and cameras for the synthetic-world tests (kept tiny so the suite stays fast)."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from payload_app.geo.camera import CameraIntrinsics, CameraModel, CameraMount
from payload_app.geo.frames import quat_from_euler_deg
from sitl.world.rasterize import CameraPose
from sitl.world.settings import ClutterSettings, TrafficSettings, WorldSettings

EMPTY_CLUTTER = ClutterSettings(building_fill=0.0, park_fraction=0.0, parking_lot_fraction=0.0, trees_per_block=0.0,
                                roof_units_per_building=0.0, hot_boxes=0, warm_patches=0, pipes=0)


def small_world_settings(seed: int = 3, moving: int = 0, parked: int = 0, empty: bool = True,
                         horizon_s: float = 300.0) -> WorldSettings:
    """A 300 m world (ortho rasters of 1200 x 1200 px), optionally without clutter."""
    return WorldSettings(
        seed=seed, size_m=300.0,
        traffic=TrafficSettings(moving=moving, parked=parked, horizon_s=horizon_s),
        clutter=EMPTY_CLUTTER if empty else ClutterSettings(),
    )


@pytest.fixture
def nadir_camera() -> CameraModel:
    """60 deg HFOV pinhole on the common plane, looking straight down (image top = vehicle nose)."""
    return CameraModel(CameraIntrinsics.from_hfov(60.0), CameraMount(pitch_deg=-90.0))


def static_pose(north_m: float, east_m: float, alt_m: float, yaw_deg: float = 0.0) -> Callable[[float], CameraPose]:
    """A camera hovering still (level body) at ``alt_m`` above the origin height."""
    q = tuple(float(x) for x in quat_from_euler_deg(0.0, 0.0, yaw_deg))
    pose = CameraPose((north_m, east_m, -alt_m), q)  # type: ignore[arg-type]
    return lambda t_s: pose
