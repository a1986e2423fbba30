"""Gated global nearest-neighbour association of predicted tracks and ground measurements.

Cost of pairing track t with measurement j is the negative log-likelihood (up to a constant)
``d2 + ln det S`` with ``S = P_t + R_j`` (2x2, m^2) and ``d2`` the squared Mahalanobis distance;
pairs with ``d2`` above the gate (or of different class) are forbidden before the Hungarian
assignment (:func:`scipy.optimize.linear_sum_assignment`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

_FORBIDDEN = 1e12


def chi2_gate(probability: float, dof: int = 2) -> float:
    """Squared-Mahalanobis gate that keeps ``probability`` of true pairs."""
    if not 0.0 < probability < 1.0:
        raise ValueError(f"gate probability = {probability}: allowed range is (0, 1)")
    return float(chi2.ppf(probability, dof))


def pair_costs(
    pred_pos_ne_m: np.ndarray,
    pred_cov_ne_m2: np.ndarray,
    meas_pos_ne_m: np.ndarray,
    meas_cov_ne_m2: np.ndarray,
    max_distance_m: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """``(cost (T, J), d2 (T, J))`` for T predictions (T, 2)/(T, 2, 2) and J measurements (J, 2)/(J, 2, 2).

    Pairs farther apart than ``max_distance_m`` get ``d2 = inf`` (never inside a gate)."""
    pc, mc = pred_cov_ne_m2, meas_cov_ne_m2
    a = pc[:, 0, 0][:, None] + mc[:, 0, 0][None, :]  # S = P_t + R_j, element by element, (T, J)
    b = pc[:, 0, 1][:, None] + mc[:, 0, 1][None, :]
    c = pc[:, 1, 1][:, None] + mc[:, 1, 1][None, :]
    dn = meas_pos_ne_m[:, 0][None, :] - pred_pos_ne_m[:, 0][:, None]
    de = meas_pos_ne_m[:, 1][None, :] - pred_pos_ne_m[:, 1][:, None]
    det = a * c - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        d2 = (c * dn * dn - 2.0 * b * dn * de + a * de * de) / det
        cost = d2 + np.log(det)
    bad = ~(np.isfinite(d2) & (det > 0)) | (dn * dn + de * de > max_distance_m**2)
    d2[bad] = np.inf
    cost[bad] = np.inf
    return cost, d2


@dataclass(frozen=True)
class Assignment:
    """Index pairs ``(track, measurement)`` and the indices left unmatched on each side."""

    pairs: list[tuple[int, int]]
    unmatched_tracks: list[int]
    unmatched_measurements: list[int]


def assign(cost: np.ndarray, d2: np.ndarray, gate_d2: float, allowed: np.ndarray | None = None) -> Assignment:
    """Hungarian assignment on ``cost`` (T, J) among pairs with ``d2 <= gate_d2`` (and ``allowed``)."""
    n_t, n_j = cost.shape
    ok = d2 <= gate_d2
    if allowed is not None:
        ok &= allowed
    if n_t == 0 or n_j == 0 or not ok.any():
        return Assignment([], list(range(n_t)), list(range(n_j)))
    masked = np.where(ok, cost, _FORBIDDEN)
    rows, cols = linear_sum_assignment(masked)
    pairs = [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if ok[r, c]]
    used_t = {p[0] for p in pairs}
    used_j = {p[1] for p in pairs}
    return Assignment(pairs, [t for t in range(n_t) if t not in used_t], [j for j in range(n_j) if j not in used_j])
