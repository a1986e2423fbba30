"""Multi-target tracker on the local ground plane.

Call :meth:`Tracker.update` once per frame set, with the frame's geolocated targets (possibly
none), the frame's autopilot time and, when known, the camera's ground footprint. Each call:

1. predicts every track to the frame time (real time step, constant velocity);
2. associates high-score targets with all tracks (Mahalanobis gate, then Hungarian);
3. associates the remaining low-score targets with the remaining confirmed tracks (ByteTrack);
4. updates matched tracks with the target's own covariance;
5. books a miss for unmatched tracks predicted inside the footprint, lets the others coast;
6. starts tentative tracks from unmatched high-score targets.

It returns every live track plus, once, those deleted in this call (state ``lost``).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pymap3d

from payload_app.track.association import Assignment, assign, chi2_gate, pair_costs
from payload_app.track.kalman import KalmanBank
from payload_app.track.lifecycle import TrackRecord, TrackState
from payload_app.track.settings import TrackerSettings
from payload_app.types import Footprint, GeoTarget, Track

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class _Measurements:
    """One frame's usable targets as arrays: ``pos`` (J, 2), ``cov`` (J, 2, 2) incl. the floor."""

    targets: list[GeoTarget]
    pos: np.ndarray
    cov: np.ndarray
    score: np.ndarray
    class_id: np.ndarray

    @classmethod
    def from_targets(cls, targets: Sequence[GeoTarget], floor_m: float) -> tuple[_Measurements, int]:
        """Usable targets (finite position, finite positive semi-definite covariance, finite score)
        and the number dropped."""
        if not targets:
            empty = np.zeros(0)
            return cls([], np.zeros((0, 2)), np.zeros((0, 2, 2)), empty, empty.astype(int)), 0
        pos = np.array([t.pos_ned_m[:2] for t in targets], dtype=float)
        cov = np.array([t.cov_ne_m2 for t in targets], dtype=float)
        score = np.array([t.detection.score for t in targets], dtype=float)
        det = cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] * cov[:, 1, 0]
        ok = (np.isfinite(pos).all(axis=1) & np.isfinite(cov).all(axis=(1, 2)) & np.isfinite(score)
              & (cov[:, 0, 0] >= 0) & (cov[:, 1, 1] >= 0) & (det >= 0))
        kept = [t for t, good in zip(targets, ok, strict=True) if good]
        cls_ids = np.array([t.detection.class_id for t in kept], dtype=int)
        meas = cls(kept, pos[ok], cov[ok] + floor_m**2 * np.eye(2)[None], score[ok], cls_ids)
        return meas, int((~ok).sum())

    def subset(self, idx: np.ndarray) -> _Measurements:
        return _Measurements([self.targets[i] for i in idx], self.pos[idx], self.cov[idx], self.score[idx],
                             self.class_id[idx])


class Tracker:
    """Ground-plane multi-target tracker; see the module docstring for one update's steps."""

    def __init__(self, settings: TrackerSettings) -> None:
        self.settings = settings
        self._gate_d2 = chi2_gate(settings.gate_probability)
        self._records: list[TrackRecord] = []
        self._bank = KalmanBank()
        self._next_id = 1
        self._t_boot_ms: float | None = None
        self.dropped_targets = 0
        """Targets ignored because their position, covariance or score was not usable."""

    def reset(self) -> None:
        """Forget every track (e.g. after an autopilot reboot); ids keep counting up."""
        self._records.clear()
        self._bank = KalmanBank()
        self._t_boot_ms = None

    @property
    def tracks(self) -> list[Track]:
        """The live tracks as of the last update."""
        return self._snapshots()

    def update(
        self, targets: Sequence[GeoTarget], t_boot_ms: float, footprint: Footprint | None = None
    ) -> list[Track]:
        """Advance to ``t_boot_ms`` (autopilot ms) with this frame's targets; see the module doc."""
        s = self.settings
        if not np.isfinite(t_boot_ms):
            log.warning("tracker: frame time t_boot_ms = %r is not finite; frame ignored", t_boot_ms)
            return self.tracks
        if self._t_boot_ms is not None and t_boot_ms < self._t_boot_ms:
            log.warning("tracker: frame time %.1f ms precedes the last one (%.1f ms); frame ignored",
                        t_boot_ms, self._t_boot_ms)
            return self.tracks
        dt_s = 0.0 if self._t_boot_ms is None else (t_boot_ms - self._t_boot_ms) / 1000.0
        self._t_boot_ms = t_boot_ms
        self._bank.predict(dt_s, s.accel_sigma_m_s2)
        for r in self._records:
            r.t_boot_ms = t_boot_ms
            r.updated = False

        meas, dropped = _Measurements.from_targets(targets, s.min_meas_sigma_m)
        self.dropped_targets += dropped
        high = meas.subset(np.flatnonzero(meas.score >= s.high_score))
        low = meas.subset(np.flatnonzero((meas.score >= s.low_score) & (meas.score < s.high_score)))

        first = self._associate(np.arange(len(self._records)), high)
        leftover = [i for i in first.unmatched_tracks if self._records[i].state is not TrackState.TENTATIVE]
        self._associate(np.asarray(leftover, dtype=int), low)
        self._book_misses(footprint, t_boot_ms)
        self._births(high.subset(np.asarray(first.unmatched_measurements, dtype=int)), t_boot_ms)
        out = self._snapshots()
        self._drop_lost()
        return out

    # ---- steps ----------------------------------------------------------------------------------
    @staticmethod
    def _in_view(footprint: Footprint | None, points_ne_m: np.ndarray) -> np.ndarray:
        """(N,) bool; everything counts as in view without a footprint or when the footprint fails."""
        if footprint is None:
            return np.ones(len(points_ne_m), dtype=bool)
        try:
            inside = np.asarray(footprint.contains(points_ne_m), dtype=bool).reshape(-1)
            if inside.shape != (len(points_ne_m),):
                raise ValueError(f"footprint.contains returned {inside.shape[0]} flags for {len(points_ne_m)} points")
        except Exception as exc:  # a caller's footprint must not stop tracking
            log.warning("tracker: footprint test failed (%s); treating every track as in view", exc)
            return np.ones(len(points_ne_m), dtype=bool)
        return inside

    def _book_misses(self, footprint: Footprint | None, t_boot_ms: float) -> None:
        """Miss (in view) or coast (out of view) for every track without a detection this frame."""
        unmatched = np.array([i for i, r in enumerate(self._records) if not r.updated], dtype=int)
        if len(unmatched):
            in_view = self._in_view(footprint, self._bank.pos_ne_m[unmatched])
            for i, seen in zip(unmatched, in_view, strict=True):
                self._records[i].no_hit(bool(seen), t_boot_ms, self.settings)

    def _drop_lost(self) -> None:
        alive = np.array([r.state is not TrackState.LOST for r in self._records], dtype=bool)
        if not alive.all():
            self._records = [r for r, a in zip(self._records, alive, strict=True) if a]
            self._bank.keep(alive)

    def _associate(self, rows: np.ndarray, meas: _Measurements) -> Assignment:
        """Gate, assign (Hungarian) and update the matched tracks ``rows`` with their targets."""
        bank = self._bank
        cost, d2 = pair_costs(bank.pos_ne_m[rows], bank.cov_ne_m2[rows], meas.pos, meas.cov,
                              self.settings.gate_max_distance_m)
        classes = np.array([self._records[i].class_id for i in rows], dtype=int)
        result = assign(cost, d2, self._gate_d2, classes[:, None] == meas.class_id[None, :])
        if result.pairs:
            pair_rows = np.array([rows[i] for i, _ in result.pairs], dtype=int)
            pair_meas = np.array([j for _, j in result.pairs], dtype=int)
            bank.update(pair_rows, meas.pos[pair_meas], meas.cov[pair_meas])
            for r, j in zip(pair_rows, pair_meas, strict=True):
                self._records[r].hit(meas.targets[j], self.settings)
        return result

    def _births(self, meas: _Measurements, t_boot_ms: float) -> None:
        s = self.settings
        room = max(0, s.max_tracks - len(self._records))
        if len(meas.targets) > room:
            log.warning("tracker: %d live tracks (max_tracks = %d); %d new tracks refused",
                        len(self._records), s.max_tracks, len(meas.targets) - room)
            meas = meas.subset(np.arange(room))
        if not meas.targets:
            return
        self._bank.append(meas.pos, meas.cov, s.init_speed_sigma_m_s)
        for target in meas.targets:
            score = target.detection.score
            self._records.append(TrackRecord(
                track_id=self._next_id,
                class_id=target.detection.class_id,
                t_boot_ms=t_boot_ms,
                anchor=target,
                state=TrackState.CONFIRMED if s.confirm_hits <= 1 else TrackState.TENTATIVE,
                best_score=score,
                last_score=score,
                modalities=target.detection.modalities,
                first_seen_boot_ms=target.t_boot_ms,
                last_seen_boot_ms=target.t_boot_ms,
            ))
            self._next_id += 1

    def _snapshots(self) -> list[Track]:
        """Public tracks; geodetic positions from each track's anchor target in one pymap3d call."""
        records = self._records
        if not records:
            return []
        pos = self._bank.pos_ne_m
        anchors = np.array([(*r.anchor.pos_ned_m[:2], r.anchor.lat_deg, r.anchor.lon_deg, r.anchor.alt_amsl_m)
                            for r in records])
        d = pos - anchors[:, :2]
        lat, lon, _ = pymap3d.ned2geodetic(d[:, 0], d[:, 1], np.zeros(len(d)), anchors[:, 2], anchors[:, 3],
                                           anchors[:, 4])
        lat, lon = np.atleast_1d(lat).tolist(), np.atleast_1d(lon).tolist()
        x, p = self._bank.x, self._bank.p
        coast_sigma = self.settings.coast_accel_sigma_m_s2
        if coast_sigma is not None:
            coasting = np.array([i for i, r in enumerate(records) if r.state is TrackState.COASTING], dtype=int)
            if len(coasting):
                p = p.copy()
                p[coasting] = self._bank.predicted_cov(coasting, coast_sigma)
        return [r.snapshot(x[i], p[i], lat[i], lon[i]) for i, r in enumerate(records)]
