"""First-order propagation of geolocation errors to a horizontal covariance.

Error model (all 1-sigma, independent, zero mean):

* pixel: ``sigma_pixel_px`` on u and on v;
* attitude: a small rotation of the camera's pointing about the vehicle's body axes
  (``R_true = R_ned_frd exp([d_roll, d_pitch, d_yaw]) R_ned_frd^T R_meas``), with
  ``sigma_roll_deg``, ``sigma_pitch_deg``, ``sigma_yaw_deg``; the same for a gimbal's attitude;
* altitude: the camera's height above the ground plane, ``sigma_altitude_m``;
* timing: the frame time stamp off by ``dt`` (``sigma_timing_ms``), which moves the camera by
  ``vel_ned_m_s * dt`` and turns it by ``rate_frd_rad_s * dt`` when the body rate is known.

The ground point is a smooth function g(p) of these seven parameters; the Jacobian is taken by
central differences evaluated as one vectorised batch (15 rays), and ``cov = J diag(sigma^2) J^T``.
The ground is the local horizontal plane through the nominal hit (terrain slope ignored).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from payload_app.geo.camera import CameraModel

_N_PARAMS = 7
_STEPS = np.array([0.5, 0.5, 1e-4, 1e-4, 1e-4, 0.1, 1e-3])
"""Finite-difference steps: px, px, rad, rad, rad, m, s."""


@dataclass(frozen=True)
class ErrorModel:
    """1-sigma input errors (see the module docstring)."""

    sigma_pixel_px: float = 1.0
    sigma_roll_deg: float = 0.5
    sigma_pitch_deg: float = 0.5
    sigma_yaw_deg: float = 0.5
    sigma_altitude_m: float = 1.0
    sigma_timing_ms: float = 10.0

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"ErrorModel.{name} = {value}: must be a finite number >= 0")

    @property
    def sigmas(self) -> np.ndarray:
        """(7,) sigmas in parameter units: px, px, rad, rad, rad, m, s."""
        return np.array([
            self.sigma_pixel_px,
            self.sigma_pixel_px,
            np.radians(self.sigma_roll_deg),
            np.radians(self.sigma_pitch_deg),
            np.radians(self.sigma_yaw_deg),
            self.sigma_altitude_m,
            self.sigma_timing_ms / 1000.0,
        ])


def perturbed_ground_points(
    camera: CameraModel,
    uv_px: np.ndarray,
    cam_pos_ned_m: np.ndarray,
    r_ned_frd: np.ndarray,
    r_ned_optical: np.ndarray,
    ground_down_m: float,
    vel_ned_m_s: np.ndarray,
    rate_frd_rad_s: np.ndarray,
    params: np.ndarray,
) -> np.ndarray:
    """Ground points (M, 3) for M parameter vectors ``params`` (M, 7) (see module docstring).

    NaN rows where a perturbed ray misses the plane.
    """
    p = np.atleast_2d(params)
    uv = np.asarray(uv_px, dtype=float)[None, :] + p[:, 0:2]
    rays_opt = camera.optical_rays(uv)  # (M, 3)
    rotvec_body = p[:, 2:5] + rate_frd_rad_s[None, :] * p[:, 6:7]
    turn_body = Rotation.from_rotvec(rotvec_body).as_matrix()  # (M, 3, 3)
    left = r_ned_frd[None] @ turn_body @ r_ned_frd.T[None]
    rays_ned = np.einsum("mij,jk,mk->mi", left, r_ned_optical, rays_opt)
    cam = cam_pos_ned_m[None, :] + vel_ned_m_s[None, :] * p[:, 6:7]
    cam[:, 2] = cam[:, 2] + p[:, 5]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(rays_ned[:, 2] > 1e-9, (ground_down_m - cam[:, 2]) / rays_ned[:, 2], np.nan)
    t = np.where(t > 0, t, np.nan)
    return cam + rays_ned * t[:, None]


def horizontal_covariance(
    camera: CameraModel,
    uv_px: np.ndarray,
    cam_pos_ned_m: np.ndarray,
    r_ned_frd: np.ndarray,
    r_ned_optical: np.ndarray,
    ground_down_m: float,
    errors: ErrorModel,
    vel_ned_m_s: np.ndarray | None = None,
    rate_frd_rad_s: np.ndarray | None = None,
) -> np.ndarray:
    """2x2 north/east covariance (m^2) of the ground point of pixel ``uv_px`` (2,).

    ``r_ned_frd`` is the body attitude matrix (the axes of the attitude error), ``r_ned_optical``
    the full camera rotation actually used (mount or gimbal). Returns a matrix of NaN when a
    perturbed ray misses the ground (the caller rejects such a geometry).
    """
    vel = np.zeros(3) if vel_ned_m_s is None else np.asarray(vel_ned_m_s, dtype=float)
    rate = np.zeros(3) if rate_frd_rad_s is None else np.asarray(rate_frd_rad_s, dtype=float)
    deltas = np.vstack([np.diag(_STEPS), -np.diag(_STEPS)])  # (14, 7)
    pts = perturbed_ground_points(camera, uv_px, cam_pos_ned_m, r_ned_frd, r_ned_optical, ground_down_m,
                                  vel, rate, deltas)[:, :2]
    jac = ((pts[:_N_PARAMS] - pts[_N_PARAMS:]) / (2.0 * _STEPS)[:, None]).T  # (2, 7)
    sig2 = errors.sigmas**2
    cov = (jac * sig2[None, :]) @ jac.T
    return np.asarray(0.5 * (cov + cov.T))
