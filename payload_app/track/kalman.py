"""Constant-velocity Kalman filters on the local ground plane, one bank for all tracks.

State per track ``x = [north_m, east_m, vn_m_s, ve_m_s]`` in local NED with covariance ``P``
(4x4); measurements are north/east positions (metres) with their own 2x2 covariance from the
geolocation. The process noise is filterpy's discrete white-noise acceleration model
(:func:`filterpy.common.Q_discrete_white_noise`): an unknown acceleration of 1-sigma
``accel_sigma_m_s2``, constant over one step. Each prediction is **one step from the track's
last update** (``F(T) P_u F(T)^T + Q(T)`` with ``T`` the time since that update), not a chain
of frame-length steps: a vehicle that brakes, speeds up or turns keeps doing so for seconds,
so the position uncertainty of a coasting track grows as ``accel_sigma T^2 / 2`` whatever the
frame rate. A chain of independent frame-length steps would grow it only as
``accel_sigma sqrt(dt T^3 / 3)``, ten times too slow after 10 s at 2 Hz against the SITL traffic
(``sitl/world/traffic.py``: 1.8 m/s^2 acceleration, 2.8 m/s^2 braking, 4.5 m/s turns), whose
constant-velocity prediction errors from the exact state have 95th percentiles of 2.2, 8.4, 29,
55 m after 1, 2, 4, 6 s: 1.5 m/s^2 covers them (2.45 sigma = 1.8, 7.4, 29, 66 m). For a track
updated every frame the two are the same. The predict/update equations are filterpy's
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
    """Stacked filters: ``x`` (T, 4) and ``p`` (T, 4, 4), row i belonging to track i; ``x_u``,
    ``p_u`` the state at each filter's last update (or birth), ``since_u_s`` (T,) the time since."""

    def __init__(self) -> None:
        self.x = np.zeros((0, 4))
        self.p = np.zeros((0, 4, 4))
        self.x_u = np.zeros((0, 4))
        self.p_u = np.zeros((0, 4, 4))
        self.since_u_s = np.zeros(0)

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
        self.x_u = np.concatenate([self.x_u, x])
        self.p_u = np.concatenate([self.p_u, p])
        self.since_u_s = np.concatenate([self.since_u_s, np.zeros(k)])

    def keep(self, mask: np.ndarray) -> None:
        """Drop the filters where ``mask`` (T,) is False."""
        self.x = self.x[mask]
        self.p = self.p[mask]
        self.x_u = self.x_u[mask]
        self.p_u = self.p_u[mask]
        self.since_u_s = self.since_u_s[mask]

    def predict(self, dt_s: float, accel_sigma_m_s2: float) -> None:
        """Advance every filter by ``dt_s``: ``x = F(T) x_u``, ``P = F(T) P_u F(T)^T + Q(T)`` with
        ``T`` the time since its last update (see the module doc)."""
        if dt_s <= 0 or not len(self):
            return
        self.since_u_s = self.since_u_s + dt_s
        for t_s in np.unique(self.since_u_s):  # one group per distinct time since update
            rows = self.since_u_s == t_s
            f = cv_transition(float(t_s))
            self.x[rows] = self.x_u[rows] @ f.T
            self.p[rows] = f[None] @ self.p_u[rows] @ f.T[None] + cv_process_noise(float(t_s), accel_sigma_m_s2)[None]

    def predicted_cov(self, rows: np.ndarray, accel_sigma_m_s2: float) -> np.ndarray:
        """(K, 4, 4) covariance of filters ``rows`` predicted from their last update over
        ``since_u_s`` with another process noise (the filters are not changed)."""
        out = np.empty((len(rows), 4, 4))
        for k, i in enumerate(rows.tolist()):
            t_s = float(self.since_u_s[i])
            f = cv_transition(t_s)
            q = cv_process_noise(t_s, accel_sigma_m_s2) if t_s > 0 else np.zeros((4, 4))
            out[k] = f @ self.p_u[i] @ f.T + q
        return out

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
        self.x_u[rows] = x
        self.p_u[rows] = p
        self.since_u_s[rows] = 0.0
