"""Constant-velocity Kalman filters on the local ground plane, one bank for all tracks.

State per track ``x = [north_m, east_m, vn_m_s, ve_m_s]`` in local NED with covariance ``P``
(4x4); measurements are north/east positions (metres) with their own 2x2 covariance from the
geolocation. The process noise is filterpy's discrete white-noise acceleration model
(:func:`filterpy.common.Q_discrete_white_noise`). The predict/update equations are filterpy's
``KalmanFilter`` ones (update in Joseph form) evaluated for every track at once with numpy: a
per-object filterpy update costs ~30 us in Python, 1.5 ms for 50 tracks, which alone would eat
the 2 ms update budget. The test-suite checks the bank against ``filterpy.kalman.KalmanFilter``.
"""

from __future__ import annotations

import numpy as np
from filterpy.common import Q_discrete_white_noise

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


class KalmanBank:
    """Stacked filters: ``x`` (T, 4) and ``p`` (T, 4, 4), row i belonging to track i."""

    def __init__(self) -> None:
        self.x = np.zeros((0, 4))
        self.p = np.zeros((0, 4, 4))

    def __len__(self) -> int:
        return len(self.x)

    @property
    def pos_ne_m(self) -> np.ndarray:
        """(T, 2) predicted/filtered positions."""
        return self.x[:, :2]

    @property
    def cov_ne_m2(self) -> np.ndarray:
        """(T, 2, 2) position covariances."""
        return self.p[:, :2, :2]

    def append(self, pos_ne_m: np.ndarray, cov_ne_m2: np.ndarray, speed_sigma_m_s: float) -> None:
        """New filters (K of them) at measured positions with zero velocity of ``speed_sigma_m_s``."""
        k = len(pos_ne_m)
        x = np.zeros((k, 4))
        x[:, :2] = pos_ne_m
        p = np.zeros((k, 4, 4))
        p[:, :2, :2] = cov_ne_m2
        p[:, 2, 2] = p[:, 3, 3] = speed_sigma_m_s**2
        self.x = np.concatenate([self.x, x])
        self.p = np.concatenate([self.p, p])

    def keep(self, mask: np.ndarray) -> None:
        """Drop the filters where ``mask`` (T,) is False."""
        self.x = self.x[mask]
        self.p = self.p[mask]

    def predict(self, dt_s: float, accel_sigma_m_s2: float) -> None:
        """``x <- F x``, ``P <- F P F^T + Q`` for every filter."""
        if dt_s <= 0 or not len(self):
            return
        f = cv_transition(dt_s)
        self.x = self.x @ f.T
        self.p = f[None] @ self.p @ f.T[None] + cv_process_noise(dt_s, accel_sigma_m_s2)[None]

    def update(self, rows: np.ndarray, z_ne_m: np.ndarray, r_ne_m2: np.ndarray) -> None:
        """Position update of filters ``rows`` (K,) with measurements (K, 2) of covariance (K, 2, 2).

        Joseph form ``P <- (I - K H) P (I - K H)^T + K R K^T`` as filterpy's ``KalmanFilter.update``.
        """
        if len(rows) == 0:
            return
        x, p = self.x[rows], self.p[rows]
        s = p[:, :2, :2] + r_ne_m2  # H P H^T + R
        gain = p[:, :, :2] @ np.linalg.inv(s)  # P H^T S^-1, (K, 4, 2)
        y = z_ne_m - x[:, :2]
        x = x + np.einsum("kij,kj->ki", gain, y)
        i_kh = np.eye(4)[None] - gain @ H_POS[None]
        p = i_kh @ p @ np.transpose(i_kh, (0, 2, 1)) + gain @ r_ne_m2 @ np.transpose(gain, (0, 2, 1))
        self.x[rows] = x
        self.p[rows] = p
