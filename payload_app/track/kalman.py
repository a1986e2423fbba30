"""Constant-velocity Kalman filter on the local ground plane (filterpy).

State ``x = [north_m, east_m, vn_m_s, ve_m_s]`` in local NED; measurements are north/east
positions (metres) with their own 2x2 covariance from the geolocation.
"""

from __future__ import annotations

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

H_POS = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
"""Measurement matrix: position out of ``[n, e, vn, ve]``."""


def cv_transition(dt_s: float) -> np.ndarray:
    """4x4 constant-velocity transition over ``dt_s`` seconds."""
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt_s
    return f


def cv_process_noise(dt_s: float, accel_sigma_m_s2: float) -> np.ndarray:
    """4x4 discrete white-noise-acceleration covariance for ``[n, e, vn, ve]`` ordering."""
    return np.asarray(
        Q_discrete_white_noise(dim=2, dt=dt_s, var=accel_sigma_m_s2**2, block_size=2, order_by_dim=False)
    )


def new_filter(pos_ne_m: np.ndarray, cov_ne_m2: np.ndarray, speed_sigma_m_s: float) -> KalmanFilter:
    """A filter started at a measured position with zero velocity of ``speed_sigma_m_s`` sigma."""
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x = np.array([pos_ne_m[0], pos_ne_m[1], 0.0, 0.0])
    kf.P = np.zeros((4, 4))
    kf.P[:2, :2] = cov_ne_m2
    kf.P[2, 2] = kf.P[3, 3] = speed_sigma_m_s**2
    kf.H = H_POS
    return kf
