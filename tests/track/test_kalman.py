"""The vectorised Kalman bank agrees with filterpy's KalmanFilter step by step."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from payload_app.track.kalman import H_POS, KalmanBank, cv_process_noise, cv_transition


def test_bank_matches_filterpy_kalman_filter() -> None:
    rng = np.random.default_rng(0)
    n = 5
    pos = rng.normal(0, 50, (n, 2))
    cov = np.array([[[2.0, 0.3], [0.3, 1.0]]] * n)
    bank = KalmanBank()
    bank.append(pos, cov, speed_sigma_m_s=10.0)
    refs = []
    for i in range(n):
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x = bank.x[i].copy()
        kf.P = bank.p[i].copy()
        kf.H = H_POS
        refs.append(kf)
    last = [(kf.x.copy(), kf.P.copy()) for kf in refs]  # each filter's state at its last update
    since = np.zeros(n)
    for _ in range(30):
        dt = float(rng.uniform(0.05, 0.3))
        bank.predict(dt, 1.5)
        since += dt
        for i, kf in enumerate(refs):  # one step from the last update (see the kalman module doc)
            kf.x, kf.P = last[i][0].copy(), last[i][1].copy()
            kf.predict(F=cv_transition(since[i]), Q=cv_process_noise(since[i], 1.5))
        rows = np.flatnonzero(rng.random(n) < 0.7)
        z = bank.x[rows, :2] + rng.normal(0, 1, (len(rows), 2))
        r = np.array([np.diag(rng.uniform(0.5, 3.0, 2)) for _ in rows]).reshape(-1, 2, 2)
        bank.update(rows, z, r)
        for k, i in enumerate(rows):
            refs[i].update(z[k], R=r[k])
            last[i] = (refs[i].x.copy(), refs[i].P.copy())
            since[i] = 0.0
        for i, kf in enumerate(refs):
            np.testing.assert_allclose(bank.x[i], kf.x, atol=1e-9)
            np.testing.assert_allclose(bank.p[i], kf.P, atol=1e-9)


def test_keep_and_empty_bank() -> None:
    bank = KalmanBank()
    bank.predict(0.1, 1.0)
    bank.update(np.array([], dtype=int), np.zeros((0, 2)), np.zeros((0, 2, 2)))
    bank.append(np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([np.eye(2)] * 2), 5.0)
    bank.keep(np.array([False, True]))
    assert len(bank) == 1 and bank.pos_ne_m.tolist() == [[3.0, 4.0]]
    assert bank.p[0, 2, 2] == 25.0


def test_coasting_uncertainty_grows_with_a_sustained_acceleration_whatever_the_frame_rate() -> None:
    """After T s without an update the position sigma is at least accel_sigma T^2 / 2, at 2 or 20 Hz."""
    for rate_hz in (2.0, 20.0):
        bank = KalmanBank()
        bank.append(np.zeros((1, 2)), np.array([np.eye(2) * 1e-6]), speed_sigma_m_s=1e-3)
        for _ in range(int(10 * rate_hz)):
            bank.predict(1.0 / rate_hz, 1.5)
        sigma_n = float(np.sqrt(bank.p[0, 0, 0]))
        assert sigma_n == pytest.approx(1.5 * 10.0**2 / 2, rel=0.01)
