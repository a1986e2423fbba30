"""The vectorised Kalman bank agrees with filterpy's KalmanFilter step by step."""

from __future__ import annotations

import numpy as np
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
    for _ in range(30):
        dt = float(rng.uniform(0.05, 0.3))
        bank.predict(dt, 1.5)
        for kf in refs:
            kf.predict(F=cv_transition(dt), Q=cv_process_noise(dt, 1.5))
        rows = np.flatnonzero(rng.random(n) < 0.7)
        z = bank.x[rows, :2] + rng.normal(0, 1, (len(rows), 2))
        r = np.array([np.diag(rng.uniform(0.5, 3.0, 2)) for _ in rows]).reshape(-1, 2, 2)
        bank.update(rows, z, r)
        for k, i in enumerate(rows):
            refs[i].update(z[k], R=r[k])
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
