"""Truth at a time: which vehicles are present (and visible) at a frame time, and where.

**Truth at a time.** A vehicle is present at time ``t`` when it has a truth point within
``tol`` (a quarter of the median frame period) of ``t``, or ``t`` lies between two of its
consecutive points with no truth frame time in between (then it is interpolated linearly). A
vehicle missing from some frames therefore has a gap there: nothing is interpolated across it.
It is *visible* at ``t`` when its nearest point (both points, between two) says so. Ground
truth for tracking is the visible vehicles at each frame time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from payload_app.track.run_files import PointSeries


def _frame_times(truth: PointSeries) -> np.ndarray:
    return np.unique(np.round(truth.t_unix_s, 6))


@dataclass(frozen=True)
class _VehicleTruth:
    vehicle_id: int
    t_unix_s: np.ndarray
    ne_m: np.ndarray
    visible: np.ndarray
    joined: np.ndarray
    """(len - 1,) True where consecutive points have no truth frame time between them."""


class TruthIndex:
    """Per-vehicle truth trajectories, present only where truth lists them (see the module doc)."""

    def __init__(self, truth: PointSeries) -> None:
        self.frame_times = _frame_times(truth)
        period = float(np.median(np.diff(self.frame_times))) if len(self.frame_times) > 1 else 1.0
        self.tol_s = 0.25 * period
        self._vehicles: list[_VehicleTruth] = []
        for vid in np.unique(truth.ids):
            sel = truth.ids == vid
            ts = truth.t_unix_s[sel]
            between = (np.searchsorted(self.frame_times, ts[1:] - self.tol_s, side="left")
                       - np.searchsorted(self.frame_times, ts[:-1] + self.tol_s, side="right"))
            self._vehicles.append(_VehicleTruth(int(vid), ts, truth.ne_m[sel], truth.visible[sel], between <= 0))
        self._cache: dict[tuple[float, bool], tuple[np.ndarray, np.ndarray]] = {}

    def at(self, t_unix_s: float, visible_only: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """``(vehicle_ids (V,), ne_m (V, 2))`` of the vehicles present (and visible) at a time."""
        key = (round(float(t_unix_s), 6), visible_only)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        ids, pos = [], []
        t = float(t_unix_s)
        for v in self._vehicles:
            found = self._one(v, t, visible_only)
            if found is not None:
                ids.append(v.vehicle_id)
                pos.append(found)
        out = np.array(ids, dtype=int), np.array(pos, dtype=float).reshape(-1, 2)
        if len(self._cache) < 200_000:
            self._cache[key] = out
        return out

    def _one(self, v: _VehicleTruth, t: float, visible_only: bool) -> np.ndarray | None:
        ts = v.t_unix_s
        i = int(np.searchsorted(ts, t))
        lo, hi = max(i - 1, 0), min(i, len(ts) - 1)
        near = lo if abs(ts[lo] - t) <= abs(ts[hi] - t) else hi
        if abs(ts[near] - t) <= self.tol_s:
            if visible_only and not v.visible[near]:
                return None
            if 0 < i < len(ts) and v.joined[i - 1]:
                return self._interp(v, i, t)
            return np.asarray(v.ne_m[near], dtype=float)
        if 0 < i < len(ts) and v.joined[i - 1]:
            if visible_only and not (v.visible[i - 1] and v.visible[i]):
                return None
            return self._interp(v, i, t)
        return None

    @staticmethod
    def _interp(v: _VehicleTruth, i: int, t: float) -> np.ndarray:
        t0, t1 = v.t_unix_s[i - 1], v.t_unix_s[i]
        w = 0.0 if t1 <= t0 else (t - t0) / (t1 - t0)
        return np.asarray((1.0 - w) * v.ne_m[i - 1] + w * v.ne_m[i], dtype=float)

    def segments(self) -> list[tuple[int, np.ndarray, bool]]:
        """``(vehicle_id, ne_m (K, 2), visible)`` runs of joined points with one visibility (for maps)."""
        out: list[tuple[int, np.ndarray, bool]] = []
        for v in self._vehicles:
            start = 0
            for k in range(1, len(v.t_unix_s) + 1):
                if k == len(v.t_unix_s) or not v.joined[k - 1] or v.visible[k] != v.visible[start]:
                    end = k + 1 if k < len(v.t_unix_s) and v.joined[k - 1] else k  # bridge a visibility change
                    out.append((v.vehicle_id, v.ne_m[start:end], bool(v.visible[start])))
                    start = k
        return out
