"""The renderer draws the world through the payload's own camera model: pixels land where the
pinhole maths says, and truth boxes are the projected vehicle footprints."""

from __future__ import annotations

import numpy as np
import pytest

from payload_app.geo.camera import CameraModel
from sitl.world.renderer import Renderer
from sitl.world.world import World
from tests.world.conftest import small_world_settings, static_pose

ALT_M = 100.0


@pytest.fixture(scope="module")
def scene() -> tuple[World, int]:
    world = World(small_world_settings())
    vid = world.add_parked_vehicle("car", 10.0, 0.0, 0.0, parked_for_s=600.0, paint_rgb=(0.9, 0.9, 0.9))
    return world, vid


def test_known_point_lands_on_expected_pixel(scene: tuple[World, int], nadir_camera: CameraModel) -> None:
    world, vid = scene
    frame = Renderer(world, nadir_camera).render(static_pose(0.0, 0.0, ALT_M), 5.0, "day", np.random.default_rng(0))
    (box,) = [b for b in frame.truth if b.vehicle_id == vid]
    f_px = (391 / 2) / np.tan(np.radians(30.0))
    # a car 10 m north of a nadir camera 100 m up (nose north): image column = centre, row above it
    expected_u, expected_v = 195.0, 150.0 - f_px * 10.0 / ALT_M
    x0, y0, x1, y1 = box.box_xyxy_px
    centre_u, centre_v = (x0 + x1) / 2 - 0.5, (y0 + y1) / 2 - 0.5  # back to pixel-centre coordinates
    assert centre_u == pytest.approx(expected_u, abs=1.0)
    assert centre_v == pytest.approx(expected_v, abs=1.0)
    spec = world.spec(vid)
    scale = f_px / ALT_M  # pixels per metre on the ground
    assert y1 - y0 == pytest.approx(spec.length_m * scale, abs=2.0)
    assert x1 - x0 == pytest.approx(spec.width_m * scale, abs=2.0)
    # the white car is really drawn there (brighter than the grass around it)
    rgb = frame.rgb.astype(float).mean(axis=2)
    inside = rgb[int(centre_v) - 2: int(centre_v) + 3, int(centre_u) - 1: int(centre_u) + 2].mean()
    assert inside > rgb[int(centre_v) - 2: int(centre_v) + 3, int(centre_u) + 15: int(centre_u) + 18].mean() + 40


def test_truth_box_is_projected_footprint(scene: tuple[World, int], nadir_camera: CameraModel) -> None:
    world, vid = scene
    pose_at = static_pose(-8.0, 12.0, 70.0, yaw_deg=35.0)
    frame = Renderer(world, nadir_camera).render(pose_at, 5.0, "day", np.random.default_rng(1))
    (box,) = [b for b in frame.truth if b.vehicle_id == vid]
    # independent projection of the vehicle's footprint corners (on the ground and at roof height)
    spec, pose = world.spec(vid), pose_at(5.0)
    hl, hw = spec.length_m / 2, spec.width_m / 2
    corners = np.array([[hl, hw], [hl, -hw], [-hl, hw], [-hl, -hw]])
    north = 10.0 + corners[:, 0]
    east = 0.0 + corners[:, 1]
    pts = np.concatenate([np.stack([north, east, np.zeros(4)], 1), np.stack([north, east, np.full(4, -0.85)], 1)])
    uv, _ = nadir_camera.project_ned(pts, pose.pos_ned_m, pose.q_ned_frd)
    expected = (uv[:, 0].min() + 0.5, uv[:, 1].min() + 0.5, uv[:, 0].max() + 0.5, uv[:, 1].max() + 0.5)
    np.testing.assert_allclose(box.box_xyxy_px, expected, atol=1.6)
    np.testing.assert_allclose(box.amodal_box_xyxy_px, box.box_xyxy_px, atol=1.6)
    assert box.occlusion < 0.1 and box.truncation == 0.0 and box.labelled
    assert box.truth.pos_ned_m[:2] == pytest.approx((10.0, 0.0))


def test_border_truncates_box_and_occluder_hides(nadir_camera: CameraModel) -> None:
    world = World(small_world_settings())
    f_px = (391 / 2) / np.tan(np.radians(30.0))
    edge_north = (150.0 + 0.5) / f_px * ALT_M  # ground distance of the top image edge
    cut = world.add_parked_vehicle("bus", edge_north, 0.0, 0.0, parked_for_s=600.0)
    frame = Renderer(world, nadir_camera).render(static_pose(0.0, 0.0, ALT_M), 5.0, "day", np.random.default_rng(2))
    (box,) = [b for b in frame.truth if b.vehicle_id == cut]
    assert box.box_xyxy_px[1] == 0.0  # truncated at the top border
    assert box.amodal_box_xyxy_px[1] < -5.0
    assert 0.3 < box.truncation < 0.7


def test_parked_vehicle_outside_world_is_rejected() -> None:
    world = World(small_world_settings())
    with pytest.raises(ValueError, match="outside the world"):
        world.add_parked_vehicle("car", 1000.0, 0.0, 0.0, parked_for_s=10.0)
    with pytest.raises(ValueError, match="unknown"):
        world.add_parked_vehicle("tank", 0.0, 0.0, 0.0, parked_for_s=10.0)


def test_tree_canopy_occludes_a_parked_car(nadir_camera: CameraModel) -> None:
    from sitl.world.clutter import Tree

    world = World(small_world_settings())
    vid = world.add_parked_vehicle("car", 0.0, 0.0, 0.0, parked_for_s=600.0)
    world.clutter.trees.append(Tree((1.2, 0.0), 2.5, 8.0, (0.1, 0.2, 0.08)))  # canopy over the front half
    frame = Renderer(world, nadir_camera).render(static_pose(0.0, 0.0, ALT_M), 5.0, "day", np.random.default_rng(3))
    (box,) = [b for b in frame.truth if b.vehicle_id == vid]
    assert 0.3 < box.occlusion < 0.95
    visible_h = box.box_xyxy_px[3] - box.box_xyxy_px[1]
    amodal_h = box.amodal_box_xyxy_px[3] - box.amodal_box_xyxy_px[1]
    assert visible_h < 0.8 * amodal_h  # the visible box shrinks to the uncovered rear


@pytest.mark.parametrize(("pitch_deg", "alt_m"), [(0.0, 50.0), (30.0, 100.0), (-90.0, -5.0)])
def test_views_without_ground_render_sky(pitch_deg: float, alt_m: float) -> None:
    from payload_app.geo.camera import CameraIntrinsics, CameraMount

    world = World(small_world_settings(moving=5, parked=5, empty=False, horizon_s=60.0))
    camera = CameraModel(CameraIntrinsics.from_hfov(60.0), CameraMount(pitch_deg=pitch_deg))
    frame = Renderer(world, camera).render(static_pose(0.0, 0.0, alt_m), 3.0, "day", np.random.default_rng(0))
    assert frame.rgb.shape == (301, 391, 3) and frame.thermal.shape == (301, 391)
    assert np.isfinite(frame.thermal_counts).all()
