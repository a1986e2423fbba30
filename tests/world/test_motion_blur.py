"""Frame-camera motion blur: moving vehicles smear along their own motion over the exposure."""

from __future__ import annotations

import numpy as np
import pytest

from payload_app.geo.camera import CameraModel
from sitl.world.motion_blur import MovingLayer, blur_moving_layers
from sitl.world.renderer import Renderer
from sitl.world.world import World
from tests.world.conftest import small_world_settings, static_pose


def _scene() -> tuple[np.ndarray, np.ndarray]:
    """(40, 60, 3) grey ground at 0.2 with a bright 6 x 10 px vehicle (label 7) at rows 17-22,
    columns 25-34."""
    sharp = np.full((40, 60, 3), 0.2, np.float32)
    ids = np.zeros((40, 60), np.int32)
    sharp[17:23, 25:35] = 1.0
    ids[17:23, 25:35] = 7
    return sharp, ids


def test_a_moving_layer_smears_along_its_motion_and_keeps_its_light() -> None:
    sharp, ids = _scene()
    out = blur_moving_layers(sharp.copy(), sharp, ids, [MovingLayer(7, (25, 17, 35, 23), np.array([6.0, 0.0]))],
                             np.zeros(2))
    row = out[20, :, 0]
    # the vehicle's ends ramp over its 6 px motion, its middle stays full, the ground stays 0.2
    assert row[:20] == pytest.approx(0.2, abs=1e-6) and row[41:] == pytest.approx(0.2, abs=1e-6)
    assert row[30] == pytest.approx(1.0, abs=1e-3)
    assert 0.25 < row[23] < 0.6 and 0.6 < row[26] < 0.95
    assert row[23] < row[24] < row[25] < row[26] < row[27]
    # nothing above or below it changed, and no light was made or lost
    assert np.array_equal(out[:16], sharp[:16]) and np.array_equal(out[24:], sharp[24:])
    assert float(out.sum()) == pytest.approx(float(sharp.sum()), rel=1e-4)


def test_a_layer_moving_with_the_frame_is_left_to_the_frame_blur() -> None:
    sharp, ids = _scene()
    blurred = sharp.copy()
    out = blur_moving_layers(blurred, sharp, ids, [MovingLayer(7, (25, 17, 35, 23), np.array([3.0, 1.0]))],
                             np.array([3.1, 1.0]))
    assert np.array_equal(out, sharp)


def test_a_still_layer_stays_sharp_over_a_blurred_ground() -> None:
    """A vehicle the camera tracks (no image motion) while the ground streams past."""
    sharp, ids = _scene()
    sharp[:, ::2] = 0.1  # textured ground, so its blur shows
    sharp[17:23, 25:35] = 1.0
    out = blur_moving_layers(sharp.copy(), sharp, ids, [MovingLayer(7, (25, 17, 35, 23), np.zeros(2))],
                             np.array([4.0, 0.0]))
    assert np.array_equal(out[17:23, 25:35], sharp[17:23, 25:35])


def test_night_rgb_smears_moving_vehicles_only(nadir_camera: CameraModel) -> None:
    """A still camera over moving and parked traffic at night (30 ms exposure): switching the
    blur on changes the RGB frame only on and around the moving vehicles, and along their
    motion."""
    world = World(small_world_settings(seed=8, moving=25, parked=25))
    pose = static_pose(0.0, 0.0, 70.0)
    sharp = Renderer(world, nadir_camera, world.settings.render.model_copy(update={"motion_blur": False}))
    blurred = Renderer(world, nadir_camera)
    a = sharp.render(pose, 20.0, "night", np.random.default_rng(2))
    b = blurred.render(pose, 20.0, "night", np.random.default_rng(2))
    changed = np.abs(a.rgb.astype(int) - b.rgb.astype(int)).max(axis=2) > 0
    assert changed.any()
    near_moving = np.zeros_like(changed)
    moving = {v.vehicle_id for v in world.vehicles_in(20.0, np.full(2, -200.0), np.full(2, 200.0))
              if v.speed_m_s > 0}
    for box in a.truth:
        x0, y0, x1, y1 = (round(c) for c in box.box_xyxy_px)
        if box.vehicle_id in moving:
            near_moving[max(y0 - 6, 0):y1 + 6, max(x0 - 6, 0):x1 + 6] = True
    assert near_moving.any()
    assert not (changed & ~near_moving).any()
    assert np.array_equal(a.thermal_counts, b.thermal_counts)  # the bolometer's own lag: under a pixel here
