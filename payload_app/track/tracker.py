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
from typing import Protocol

import numpy as np
import pymap3d

from payload_app.track.association import Assignment, assign, chi2_gate, pair_costs
from payload_app.track.kalman import cv_process_noise, cv_transition, new_filter
from payload_app.track.lifecycle import TrackRecord, TrackState
from payload_app.track.settings import TrackerSettings
from payload_app.types import GeoTarget, Track

log = logging.getLogger(__name__)


class Footprint(Protocol):
    """What the camera sees on the ground (e.g. :class:`payload_app.geo.footprint.GroundFootprint`)."""

    def contains(self, points_ne_m: np.ndarray) -> np.ndarray:
        """(N,) bool for (N, 2) local north/east points in metres."""
        ...


def _target_arrays(targets: Sequence[GeoTarget], floor_m: float) -> tuple[np.ndarray, np.ndarray]:
    pos = np.array([t.pos_ned_m[:2] for t in targets], dtype=float).reshape(-1, 2)
    cov = np.array([t.cov_ne_m2 for t in targets], dtype=float).reshape(-1, 2, 2)
    return pos, cov + floor_m**2 * np.eye(2)[None]


def _usable(target: GeoTarget) -> bool:
    cov = np.asarray(target.cov_ne_m2, dtype=float)
    return bool(
        np.all(np.isfinite(target.pos_ned_m[:2]))
        and np.all(np.isfinite(cov))
        and cov[0, 0] >= 0
        and cov[1, 1] >= 0
        and cov[0, 0] * cov[1, 1] - cov[0, 1] * cov[1, 0] >= 0
        and np.isfinite(target.detection.score)
    )


class Tracker:
    """Ground-plane multi-target tracker; see the module docstring for one update's steps."""

    def __init__(self, settings: TrackerSettings) -> None:
        self.settings = settings
        self._gate_d2 = chi2_gate(settings.gate_probability)
        self._records: list[TrackRecord] = []
        self._next_id = 1
        self._t_boot_ms: float | None = None
        self.dropped_targets = 0
        """Targets ignored because their position or covariance was not usable."""

    def reset(self) -> None:
        """Forget every track (e.g. after an autopilot reboot); ids keep counting up."""
        self._records.clear()
        self._t_boot_ms = None

    @property
    def tracks(self) -> list[Track]:
        """The live tracks as of the last update."""
        return self._snapshots(self._records)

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
        self._predict(dt_s, t_boot_ms)

        usable = [t for t in targets if _usable(t)]
        self.dropped_targets += len(targets) - len(usable)
        high = [t for t in usable if t.detection.score >= s.high_score]
        low = [t for t in usable if s.low_score <= t.detection.score < s.high_score]

        records = self._records
        for r in records:
            r.updated = False
        first = self._associate(records, high)
        leftover = [records[i] for i in first.unmatched_tracks if records[i].state is not TrackState.TENTATIVE]
        self._associate(leftover, low)

        unmatched = [r for r in records if not r.updated]
        if unmatched:
            if footprint is None:
                in_view = np.ones(len(unmatched), dtype=bool)
            else:
                in_view = np.asarray(footprint.contains(np.array([r.pos_ne_m for r in unmatched])), dtype=bool)
            for r, seen in zip(unmatched, in_view, strict=True):
                r.no_hit(bool(seen), t_boot_ms, s)

        for j in first.unmatched_measurements:
            self._birth(high[j], t_boot_ms)

        out = self._snapshots(self._records)
        self._records = [r for r in self._records if r.state is not TrackState.LOST]
        return out

    # ---- steps ----------------------------------------------------------------------------------
    def _predict(self, dt_s: float, t_boot_ms: float) -> None:
        if not self._records:
            return
        if dt_s > 0:
            f = cv_transition(dt_s)
            q = cv_process_noise(dt_s, self.settings.accel_sigma_m_s2)
            for r in self._records:
                r.kf.predict(F=f, Q=q)
        for r in self._records:
            r.t_boot_ms = t_boot_ms

    def _associate(self, records: list[TrackRecord], targets: list[GeoTarget]) -> Assignment:
        """Gate, assign and update matched tracks with their targets."""
        pos_t = np.array([r.pos_ne_m for r in records]).reshape(-1, 2)
        cov_t = np.array([r.cov_ne_m2 for r in records]).reshape(-1, 2, 2)
        pos_m, cov_m = _target_arrays(targets, self.settings.min_meas_sigma_m)
        cost, d2 = pair_costs(pos_t, cov_t, pos_m, cov_m)
        classes_t = np.array([r.class_id for r in records])
        classes_m = np.array([t.detection.class_id for t in targets])
        allowed = classes_t[:, None] == classes_m[None, :]
        result = assign(cost, d2, self._gate_d2, allowed)
        for i, j in result.pairs:
            rec = records[i]
            rec.kf.update(pos_m[j], R=cov_m[j])
            rec.hit(targets[j], self.settings)
        return result

    def _birth(self, target: GeoTarget, t_boot_ms: float) -> None:
        s = self.settings
        if len(self._records) >= s.max_tracks:
            log.warning("tracker: %d live tracks (max_tracks); new track refused", len(self._records))
            return
        pos, cov = _target_arrays([target], s.min_meas_sigma_m)
        rec = TrackRecord(
            track_id=self._next_id,
            class_id=target.detection.class_id,
            kf=new_filter(pos[0], cov[0], s.init_speed_sigma_m_s),
            t_boot_ms=t_boot_ms,
            anchor=target,
            state=TrackState.CONFIRMED if s.confirm_hits <= 1 else TrackState.TENTATIVE,
            best_score=target.detection.score,
            last_score=target.detection.score,
            modalities=target.detection.modalities,
            first_seen_boot_ms=target.t_boot_ms,
            last_seen_boot_ms=target.t_boot_ms,
        )
        self._next_id += 1
        self._records.append(rec)

    @staticmethod
    def _snapshots(records: list[TrackRecord]) -> list[Track]:
        """Public tracks; geodetic positions from each track's anchor target in one pymap3d call."""
        if not records:
            return []
        pos = np.array([r.pos_ne_m for r in records])
        anchor_ne = np.array([r.anchor.pos_ned_m[:2] for r in records])
        lat0 = np.array([r.anchor.lat_deg for r in records])
        lon0 = np.array([r.anchor.lon_deg for r in records])
        alt0 = np.array([r.anchor.alt_amsl_m for r in records])
        d = pos - anchor_ne
        lat, lon, _ = pymap3d.ned2geodetic(d[:, 0], d[:, 1], np.zeros(len(d)), lat0, lon0, alt0)
        lat, lon = np.atleast_1d(lat), np.atleast_1d(lon)
        return [r.snapshot(float(la), float(lo)) for r, la, lo in zip(records, lat, lon, strict=True)]
