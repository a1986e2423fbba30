"""Propagated horizontal covariance against a Monte Carlo spread of the exact model."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from payload_app.geo.camera import CameraIntrinsics, CameraModel, CameraMount
from payload_app.geo.frames import quat_from_euler_deg
from payload_app.geo.uncertainty import ErrorModel, horizontal_covariance

CAM = np.array([0.0, 0.0, -100.0])
VEL = np.array([12.0, -4.0, 0.5])
RATE = np.array([0.05, -0.1, 0.2])


def monte_carlo(model: CameraModel, uv: np.ndarray, q: np.ndarray, errors: ErrorModel, n: int,
                seed: int) -> np.ndarray:
    """Ground points of n exact re-projections with sampled input errors (independent of the code)."""
    rng = np.random.default_rng(seed)
    s = errors
    d_uv = rng.normal(0.0, s.sigma_pixel_px, (n, 2))
    d_att = rng.normal(0.0, np.radians([s.sigma_roll_deg, s.sigma_pitch_deg, s.sigma_yaw_deg]), (n, 3))
    d_alt = rng.normal(0.0, s.sigma_altitude_m, n)
    d_t = rng.normal(0.0, s.sigma_timing_ms / 1000.0, n)
    body = Rotation.from_quat(q, scalar_first=True)
    out = np.empty((n, 2))
    for i in range(n):
        q_true = (body * Rotation.from_rotvec(d_att[i] + RATE * d_t[i])).as_quat(scalar_first=True)
        cam = CAM + VEL * d_t[i] + np.array([0.0, 0.0, d_alt[i]])
        hits = model.ground_intersection((uv + d_uv[i])[None], cam, q_true, 0.0)
        out[i] = hits.points_ned_m[0, :2]
    return out


@pytest.mark.parametrize(
    ("mount_pitch_deg", "rpy", "uv"),
    [(-90.0, (0.0, 0.0, 0.0), (195.0, 150.0)), (-65.0, (3.0, -2.0, 140.0), (300.0, 60.0)),
     (-75.0, (-5.0, 4.0, -100.0), (40.0, 260.0))],
    ids=["nadir", "30-deg-off-nadir", "oblique-corner"],
)
def test_covariance_within_20_percent_of_monte_carlo(mount_pitch_deg: float, rpy: tuple, uv: tuple) -> None:
    model = CameraModel(CameraIntrinsics.from_hfov(60.0, dist=(-0.05, 0.01, 0.0, 0.0, 0.0)),
                        CameraMount(pitch_deg=mount_pitch_deg))
    errors = ErrorModel(sigma_pixel_px=1.0, sigma_roll_deg=0.5, sigma_pitch_deg=0.5, sigma_yaw_deg=1.0,
                        sigma_altitude_m=1.0, sigma_timing_ms=10.0)
    q = quat_from_euler_deg(*rpy)
    uv_arr = np.asarray(uv, dtype=float)
    r_ned_frd = Rotation.from_quat(q, scalar_first=True).as_matrix()
    cov = horizontal_covariance(model, uv_arr, CAM, r_ned_frd, model.r_ned_optical(q), 0.0, errors, VEL, RATE)
    samples = monte_carlo(model, uv_arr, q, errors, n=3000, seed=7)
    cov_mc = np.cov(samples.T)
    eig, eig_mc = np.linalg.eigvalsh(cov), np.linalg.eigvalsh(cov_mc)
    np.testing.assert_allclose(eig, eig_mc, rtol=0.2)
    assert abs(np.sqrt(np.trace(cov)) / np.sqrt(np.trace(cov_mc)) - 1.0) < 0.1
    # The principal axes agree too (unless the ellipse is nearly a circle).
    if eig_mc[1] > 1.5 * eig_mc[0]:
        v, v_mc = np.linalg.eigh(cov)[1][:, 1], np.linalg.eigh(cov_mc)[1][:, 1]
        assert abs(float(v @ v_mc)) > np.cos(np.radians(10.0))


def test_zero_errors_give_zero_covariance() -> None:
    model = CameraModel(CameraIntrinsics.from_hfov(60.0), CameraMount())
    q = quat_from_euler_deg(0, 0, 0)
    zero = ErrorModel(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    cov = horizontal_covariance(model, np.array([100.0, 100.0]), CAM, np.eye(3), model.r_ned_optical(q), 0.0, zero)
    np.testing.assert_allclose(cov, 0.0, atol=1e-12)


def test_error_model_rejects_negative_sigma() -> None:
    with pytest.raises(ValueError, match="sigma_pixel_px = -1"):
        ErrorModel(sigma_pixel_px=-1.0)


@pytest.mark.parametrize(("off_nadir_deg", "expected_m"), [(0.0, 1.75), (45.0, 3.55), (60.0, 7.2)])
def test_one_degree_pitch_error_matches_reference_figures(off_nadir_deg: float, expected_m: float) -> None:
    """REFERENCE.md: 1 deg of pitch error at 100 m AGL moves the point 1.75 / 3.55 / 7.2 m."""
    model = CameraModel(CameraIntrinsics.from_hfov(60.0), CameraMount(pitch_deg=-90.0 + off_nadir_deg))
    q = quat_from_euler_deg(0, 0, 0)
    pitch_only = ErrorModel(0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    cov = horizontal_covariance(model, np.array([195.0, 150.0]), CAM, np.eye(3), model.r_ned_optical(q), 0.0,
                                pitch_only)
    # First order is the tangent (100 m * sec^2 * 1 deg); the reference's finite 1-deg step is a bit larger.
    assert np.sqrt(cov[0, 0]) == pytest.approx(expected_m, rel=0.04)
    assert cov[1, 1] == pytest.approx(0.0, abs=1e-9)
