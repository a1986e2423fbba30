"""Camera model: golden cases against an independent pinhole computation, round trips, bad input."""

from __future__ import annotations

import time

import numpy as np
import pytest

from payload_app.geo.camera import CameraIntrinsics, CameraModel, CameraMount
from payload_app.geo.frames import quat_from_euler_deg
from tests.geo.test_frames import euler_matrix

CAM_POS = np.array([0.0, 0.0, -100.0])  # 100 m above the ground plane down = 0


def hand_ray_ned(model: CameraModel, uv: tuple[float, float], rpy_body: tuple[float, float, float]) -> np.ndarray:
    """Independent ray: pinhole (no distortion), axis swap, mount Euler, body Euler, all by hand."""
    k = model.intrinsics
    x, y = (uv[0] - k.cx_px) / k.fx_px, (uv[1] - k.cy_px) / k.fy_px
    ray_cam_frd = np.array([1.0, x, y])  # forward = z, right = x, down = y
    m = model.mount
    ray = euler_matrix(*rpy_body) @ euler_matrix(m.roll_deg, m.pitch_deg, m.yaw_deg) @ ray_cam_frd
    return ray / np.linalg.norm(ray)


def hand_ground_point(ray: np.ndarray, cam: np.ndarray, ground_down_m: float) -> np.ndarray:
    return cam + ray * (ground_down_m - cam[2]) / ray[2]


@pytest.fixture
def nadir_model() -> CameraModel:
    return CameraModel(CameraIntrinsics.from_hfov(60.0), CameraMount(pitch_deg=-90.0))


def test_from_hfov_centres_the_principal_point() -> None:
    k = CameraIntrinsics.from_hfov(60.0)
    assert (k.cx_px, k.cy_px) == (195.0, 150.0)
    assert np.isclose(k.hfov_deg, 60.0)
    assert np.isclose(k.fx_px, 195.5 / np.tan(np.radians(30.0)))


def test_nadir_centre_pixel_hits_the_point_below(nadir_model: CameraModel) -> None:
    hits = nadir_model.ground_intersection([[195.0, 150.0]], CAM_POS, quat_from_euler_deg(0, 0, 0), 0.0)
    np.testing.assert_allclose(hits.points_ned_m[0], [0, 0, 0], atol=1e-9)
    assert hits.valid[0] and np.isclose(hits.slant_range_m[0], 100.0)


def test_nadir_image_top_points_to_the_nose(nadir_model: CameraModel) -> None:
    # Heading east (yaw 90): the image top (small v) lies east of the vehicle, the image right south.
    q = quat_from_euler_deg(0, 0, 90)
    hits = nadir_model.ground_intersection([[195.0, 0.0], [390.0, 150.0]], CAM_POS, q, 0.0)
    assert hits.points_ned_m[0, 1] > 40 and abs(hits.points_ned_m[0, 0]) < 1e-6
    assert hits.points_ned_m[1, 0] < -50 and abs(hits.points_ned_m[1, 1]) < 1e-6


CASES = [
    # name, mount (roll, pitch, yaw), body (roll, pitch, yaw), pixel
    ("oblique", (0.0, -60.0, 0.0), (0.0, 0.0, 0.0), (195.0, 150.0)),
    ("rolled", (0.0, -90.0, 0.0), (12.0, 0.0, 0.0), (50.0, 250.0)),
    ("pitched-body", (0.0, -75.0, 0.0), (0.0, 8.0, 30.0), (300.0, 20.0)),
    ("yaw+180", (0.0, -80.0, 0.0), (2.0, -3.0, 179.9), (10.0, 290.0)),
    ("yaw-180", (0.0, -80.0, 0.0), (2.0, -3.0, -179.9), (10.0, 290.0)),
    ("mount-yawed", (5.0, -70.0, 45.0), (-4.0, 2.0, -120.0), (200.0, 100.0)),
]


@pytest.mark.parametrize(("name", "mount", "body", "uv"), CASES, ids=[c[0] for c in CASES])
def test_golden_ground_points_match_independent_computation(
    name: str, mount: tuple[float, float, float], body: tuple[float, float, float], uv: tuple[float, float]
) -> None:
    model = CameraModel(CameraIntrinsics.from_hfov(60.0), CameraMount(*mount))
    expected = hand_ground_point(hand_ray_ned(model, uv, body), CAM_POS, 0.0)
    hits = model.ground_intersection([uv], CAM_POS, quat_from_euler_deg(*body), 0.0)
    np.testing.assert_allclose(hits.points_ned_m[0], expected, atol=1e-6)


def test_yaw_through_180_is_continuous() -> None:
    model = CameraModel(CameraIntrinsics.from_hfov(60.0), CameraMount(pitch_deg=-70.0))
    a = model.ground_intersection([[195.0, 150.0]], CAM_POS, quat_from_euler_deg(0, 0, 179.95), 0.0)
    b = model.ground_intersection([[195.0, 150.0]], CAM_POS, quat_from_euler_deg(0, 0, -179.95), 0.0)
    assert np.linalg.norm(a.points_ned_m - b.points_ned_m) < 0.5  # 0.1 deg at ~36 m


def test_gimbal_attitude_replaces_mount_and_body() -> None:
    model = CameraModel(CameraIntrinsics.from_hfov(60.0), CameraMount(pitch_deg=-90.0))
    # Gimbal camera pitched -45 deg facing east, whatever the body does.
    gimbal_q = quat_from_euler_deg(0.0, -45.0, 90.0)
    hits = model.ground_intersection(
        [[195.0, 150.0]], CAM_POS, quat_from_euler_deg(20, 10, -50), 0.0, gimbal_q_ned_cam=gimbal_q
    )
    np.testing.assert_allclose(hits.points_ned_m[0], [0.0, 100.0, 0.0], atol=1e-6)


def test_sloped_ground_per_pixel_heights() -> None:
    model = CameraModel(CameraIntrinsics.from_hfov(60.0), CameraMount(pitch_deg=-60.0))
    q = quat_from_euler_deg(0, 0, 0)
    ray = hand_ray_ned(model, (195.0, 150.0), (0, 0, 0))
    # Plane rising 10 % to the north: down = -0.1 * north. Solve cam + t ray on that plane by hand.
    t = -CAM_POS[2] / (ray[2] + 0.1 * ray[0])
    expected = CAM_POS + t * ray
    hits = model.ground_intersection([[195.0, 150.0]], CAM_POS, q, expected[2])
    np.testing.assert_allclose(hits.points_ned_m[0], expected, atol=1e-9)
    assert np.isclose(expected[2], -0.1 * expected[0])


@pytest.mark.parametrize("dist", [(0.0,) * 5, (-0.12, 0.03, 0.001, -0.002, 0.0)])
def test_pixel_ground_pixel_round_trip_below_0_01_px(dist: tuple[float, ...]) -> None:
    model = CameraModel(CameraIntrinsics.from_hfov(60.0, dist=dist), CameraMount(roll_deg=3.0, pitch_deg=-75.0))
    rng = np.random.default_rng(1)
    uv = rng.uniform([0, 0], [390, 300], size=(500, 2))
    q = quat_from_euler_deg(4.0, -6.0, 133.0)
    hits = model.ground_intersection(uv, CAM_POS, q, 0.0)
    assert hits.valid.all()
    uv_back, in_front = model.project_ned(hits.points_ned_m, CAM_POS, q)
    assert in_front.all()
    assert np.max(np.abs(uv_back - uv)) < 0.01


def test_horizon_and_upward_rays_are_invalid() -> None:
    model = CameraModel(CameraIntrinsics.from_hfov(60.0), CameraMount(pitch_deg=0.0))  # looking at the horizon
    hits = model.ground_intersection([[195.0, 150.0], [195.0, 0.0], [195.0, 300.0]], CAM_POS,
                                     quat_from_euler_deg(0, 0, 0), 0.0, max_range_m=2000.0)
    assert not hits.valid[0] and not hits.valid[1]  # horizon, above it
    assert hits.valid[2] and np.all(np.isnan(hits.points_ned_m[:2]))


def test_points_behind_camera_are_flagged(nadir_model: CameraModel) -> None:
    uv, in_front = nadir_model.project_ned([[0, 0, 0], [0, 0, -200.0]], CAM_POS, quat_from_euler_deg(0, 0, 0))
    assert in_front.tolist() == [True, False]
    assert np.allclose(uv[0], [195.0, 150.0]) and np.all(np.isnan(uv[1]))


def test_grid_rays_match_pixel_rays_and_are_fast() -> None:
    model = CameraModel(CameraIntrinsics.from_hfov(60.0, dist=(-0.1, 0.02, 0, 0, 0)), CameraMount(pitch_deg=-80))
    q = quat_from_euler_deg(1, 2, 3)
    grid = model.grid_rays_ned(q)
    assert grid.shape == (301, 391, 3)
    np.testing.assert_allclose(grid[17, 230], model.pixel_rays_ned([[230.0, 17.0]], q)[0], atol=1e-6)
    t0 = time.perf_counter()
    for _ in range(10):
        model.grid_rays_ned(q)
    assert (time.perf_counter() - t0) / 10 < 0.02  # ~1 ms here; generous bound on a loaded machine


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"fx_px": -1.0, "fy_px": 300.0, "cx_px": 0.0, "cy_px": 0.0}, "fx_px = -1.0"),
        ({"fx_px": 300.0, "fy_px": 300.0, "cx_px": 0.0, "cy_px": 0.0, "dist": (0.1, 0.2)}, "dist"),
        ({"fx_px": 300.0, "fy_px": 300.0, "cx_px": 0.0, "cy_px": 0.0, "width_px": 0}, "width_px = 0"),
    ],
)
def test_bad_intrinsics_name_the_value(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        CameraIntrinsics(**kwargs)


def test_bad_shapes_are_rejected(nadir_model: CameraModel) -> None:
    q = quat_from_euler_deg(0, 0, 0)
    with pytest.raises(ValueError, match="uv_px must have shape"):
        nadir_model.pixel_rays_ned(np.zeros((3, 3)), q)
    with pytest.raises(ValueError, match="cam_pos_ned_m"):
        nadir_model.project_ned(np.zeros((2, 3)), [0, 0], q)
    with pytest.raises(ValueError, match="hfov_deg = 180"):
        CameraIntrinsics.from_hfov(180.0)


def test_strong_barrel_distortion_does_not_fold_far_points_into_the_image() -> None:
    k1 = -0.25  # r (1 + k1 r^2) stops growing at r = 1.155 and folds back towards the centre
    model = CameraModel(CameraIntrinsics.from_hfov(60.0, dist=(k1, 0.0, 0.0, 0.0, 0.0)), CameraMount(pitch_deg=0.0))
    q = quat_from_euler_deg(0, 0, 0)  # level, facing north: optical (x, y, z) = NED (east, down, north)
    f = model.intrinsics.fx_px
    diagonal = np.array([195.0, 150.0]) / np.hypot(195.0, 150.0)  # towards the bottom-right corner
    r = 1.385  # beyond the fold, yet inside 1.5 x the corner's radius
    naive_uv = np.array([195.0, 150.0]) + f * r * (1 + k1 * r**2) * diagonal
    assert model.in_image(naive_uv[None])[0]  # where the bare polynomial would draw it
    x, y = r * diagonal
    uv, in_front = model.project_ned(np.array([[1.0, x, y]]), [0.0, 0.0, 0.0], q)
    assert in_front[0] and np.all(np.isnan(uv[0]))
    x, y = 0.3 * diagonal
    uv, _ = model.project_ned(np.array([[1.0, x, y]]), [0.0, 0.0, 0.0], q)
    assert model.in_image(uv)[0]
