"""Events come from motion in the rendered scene, never painted on."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from payload_app.geo.camera import CameraModel
from payload_app.geo.frames import quat_from_euler_deg
from payload_app.sensors.events import NEUTRAL
from sitl.world.rasterize import CameraPose
from sitl.world.renderer import Renderer
from sitl.world.settings import EventSettings, RenderSettings
from sitl.world.world import World
from tests.world.conftest import small_world_settings, static_pose


def test_static_scene_static_camera_gives_almost_no_events(nadir_camera: CameraModel) -> None:
    world = World(small_world_settings(empty=False))
    frame = Renderer(world, nadir_camera).render(static_pose(5.0, -3.0, 80.0), 20.0, "day", np.random.default_rng(0))
    active = frame.event != NEUTRAL
    assert active.mean() < 0.01  # background activity (~0.2 Hz per pixel) and hot pixels only


def test_without_noise_a_static_scene_is_exactly_neutral(nadir_camera: CameraModel) -> None:
    quiet = RenderSettings(events=EventSettings(noise_rate_hz=0.0, hot_pixel_fraction=0.0))
    world = World(small_world_settings(empty=False))
    frame = Renderer(world, nadir_camera, quiet).render(static_pose(0, 0, 80), 20.0, "dusk", np.random.default_rng(0))
    assert len(frame.events) == 0
    assert (frame.event == NEUTRAL).all()


def test_moving_vehicle_gives_events_along_its_edges(nadir_camera: CameraModel) -> None:
    quiet = RenderSettings(events=EventSettings(noise_rate_hz=0.0, hot_pixel_fraction=0.0))
    world = World(small_world_settings(moving=1))
    t = next(t for t in np.arange(5.0, 200.0, 0.5) if world.vehicles_at(float(t))[0].speed_m_s > 6.0)
    pose = world.vehicles_at(float(t))[0]
    frame = Renderer(world, nadir_camera, quiet).render(
        static_pose(pose.north_m, pose.east_m, 60.0), float(t), "day", np.random.default_rng(1))
    (box,) = frame.truth
    x0, y0, x1, y1 = (int(v) for v in box.box_xyxy_px)
    active = frame.event != NEUTRAL
    near = np.zeros_like(active)
    pad = 10  # its sun shadow (1.5 m high at 52 deg: ~7 px here) moves with it and fires too
    near[max(y0 - pad, 0): y1 + pad, max(x0 - pad, 0): x1 + pad] = True
    assert active.sum() > 30
    assert active[near].sum() / active.sum() > 0.95  # all events are at the vehicle
    assert (frame.event[near] > NEUTRAL).any() and (frame.event[near] < NEUTRAL).any()  # ON and OFF edges
    # along edges: where the rendered image has strong gradients, not on uniform panels
    luma = cv2.GaussianBlur(frame.rgb.astype(np.float32).mean(axis=2), (0, 0), 0.7)
    grad = np.hypot(cv2.Sobel(luma, cv2.CV_32F, 1, 0), cv2.Sobel(luma, cv2.CV_32F, 0, 1))
    assert grad[active & near].mean() > 2.0 * grad[near].mean()


def test_platform_motion_gives_events(nadir_camera: CameraModel) -> None:
    world = World(small_world_settings(empty=False))
    quiet = RenderSettings(events=EventSettings(noise_rate_hz=0.0, hot_pixel_fraction=0.0))

    def flying(t_s: float) -> CameraPose:
        q = tuple(float(x) for x in quat_from_euler_deg(0.0, 0.0, 20.0 * t_s))  # yawing 20 deg/s
        return CameraPose((12.0 * t_s - 240.0, 0.0, -80.0), q)  # type: ignore[arg-type]

    frame = Renderer(world, nadir_camera, quiet).render(flying, 20.0, "day", np.random.default_rng(2))
    assert (frame.event != NEUTRAL).mean() > 0.01


def test_bad_event_settings_are_rejected() -> None:
    with pytest.raises(ValueError, match="substeps"):
        EventSettings(substeps=1)


def test_unlit_night_ground_fires_under_ego_motion_as_by_day(nadir_camera: CameraModel) -> None:
    """A DVS's log response spans ~90-120 dB: where the night frame camera sees nothing (unlit
    ground, away from street lights and lamps), platform motion still fires the textured ground
    about as much as by day. With the floor at 48 dB it fired 0.6 % of those pixels against 18 %."""
    world = World(small_world_settings(empty=False))
    quiet = RenderSettings(events=EventSettings(noise_rate_hz=0.0, hot_pixel_fraction=0.0))

    def flying(t_s: float) -> CameraPose:
        q = tuple(float(x) for x in quat_from_euler_deg(0.0, 0.0, 20.0 * t_s))
        return CameraPose((12.0 * t_s - 240.0, 0.0, -80.0), q)  # type: ignore[arg-type]

    frames = {}
    for tod in ("day", "night"):
        renderer = Renderer(world, nadir_camera, quiet)
        renderer.render(flying, 19.95, tod, np.random.default_rng(1))  # the sensor was already running
        frames[tod] = renderer.render(flying, 20.0, tod, np.random.default_rng(2))
    unlit = frames["night"].rgb.mean(axis=2) < 15
    assert unlit.mean() > 0.2  # a good part of the night frame is dark for the RGB camera
    fired = {tod: float((f.event != NEUTRAL)[unlit].mean()) for tod, f in frames.items()}
    assert fired["day"] > 0.05
    assert fired["night"] > 0.5 * fired["day"], fired
