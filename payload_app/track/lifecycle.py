"""One track's life: filter, counters and metadata, and the state transitions.

States: ``tentative`` (born, fewer than ``confirm_hits`` hits) -> ``confirmed`` (updated this
frame) <-> ``coasting`` (confirmed, not updated this frame: out of view, or missed while in view)
-> ``lost`` (deleted; reported once). Misses count only while the prediction lies inside the
camera footprint; out of view a track coasts up to ``coast_timeout_s``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from payload_app.track.settings import TrackerSettings
from payload_app.types import GeoTarget, Modality, Track


class TrackState(str, Enum):
    TENTATIVE = "tentative"
    CONFIRMED = "confirmed"
    COASTING = "coasting"
    LOST = "lost"


@dataclass
class TrackRecord:
    """Mutable tracker-internal record; :meth:`snapshot` gives the public frozen :class:`Track`.

    The filter state lives in the tracker's :class:`~payload_app.track.kalman.KalmanBank` (row i
    for record i).

    ``anchor`` is the last associated target: the tracker converts the track's NED offset from
    it to geodetic (exact to millimetres for the tens of metres a track moves between detections),
    so the tracker needs no knowledge of the geolocator's origin.
    """

    track_id: int
    class_id: int
    t_boot_ms: float
    anchor: GeoTarget
    state: TrackState = TrackState.TENTATIVE
    hits: int = 1
    misses: int = 0
    best_score: float = 0.0
    last_score: float = 0.0
    modalities: Modality = Modality.NONE
    first_seen_boot_ms: float = 0.0
    last_seen_boot_ms: float = 0.0
    in_view: bool = True
    updated: bool = True

    def hit(self, target: GeoTarget, settings: TrackerSettings) -> None:
        """Book an associated detection (the filter update is done by the tracker)."""
        score = target.detection.score
        self.hits += 1
        self.misses = 0
        self.updated = True
        self.in_view = True
        self.anchor = target
        self.last_score = score
        self.best_score = max(self.best_score, score)
        self.modalities |= target.detection.modalities
        self.last_seen_boot_ms = target.t_boot_ms
        confirmed_now = self.state is TrackState.TENTATIVE and self.hits >= settings.confirm_hits
        if confirmed_now or self.state is TrackState.COASTING:
            self.state = TrackState.CONFIRMED

    def no_hit(self, in_view: bool, t_boot_ms: float, settings: TrackerSettings) -> None:
        """Book a frame without an associated detection; may move the track to ``lost``."""
        self.updated = False
        self.in_view = in_view
        unseen_s = (t_boot_ms - self.last_seen_boot_ms) / 1000.0
        if in_view:
            self.misses += 1
        if self.state is TrackState.TENTATIVE:
            if self.misses >= settings.tentative_max_misses or unseen_s > settings.coast_timeout_s:
                self.state = TrackState.LOST
            return
        missed_in_view = in_view and self.misses >= settings.min_misses and unseen_s >= settings.miss_timeout_s
        timed_out = unseen_s > settings.coast_timeout_s
        self.state = TrackState.LOST if missed_in_view or timed_out else TrackState.COASTING

    def snapshot(self, x: np.ndarray, p: np.ndarray, lat_deg: float, lon_deg: float) -> Track:
        """Frozen public view from the filter state ``x`` (4,), ``p`` (4, 4) and its geodetic position.

        The public ``cov_ne_m2`` is the filter's position covariance **plus** the geolocation
        covariance of the last associated target: the filter treats measurements as independent
        and shrinks ``P`` as detections accumulate, but most of the geolocation error (attitude
        and heading biases, correlated GPS error, mount misalignment, terrain) is common to
        consecutive detections and does not average out, so ``P`` alone would claim an accuracy
        the track does not have (its h_acc must cover its real error).
        """
        n, e, vn, ve = x.tolist()
        geo = np.asarray(self.anchor.cov_ne_m2, dtype=float)
        if not np.isfinite(geo).all():
            geo = np.zeros((2, 2))
        (c00, c01), (c10, c11) = (p[:2, :2] + geo).tolist()
        return Track(
            track_id=self.track_id,
            class_id=self.class_id,
            state=self.state.value,
            t_boot_ms=self.t_boot_ms,
            pos_ned_m=(n, e),
            cov_ne_m2=((c00, c01), (c10, c11)),
            vel_ned_m_s=(vn, ve),
            lat_deg=lat_deg,
            lon_deg=lon_deg,
            alt_amsl_m=float(self.anchor.alt_amsl_m),
            best_score=self.best_score,
            last_score=self.last_score,
            hits=self.hits,
            modalities=self.modalities,
            first_seen_boot_ms=self.first_seen_boot_ms,
            last_seen_boot_ms=self.last_seen_boot_ms,
            last_box_xyxy_px=self.anchor.detection.box_xyxy_px,
            extra={"misses": float(self.misses), "in_view": float(self.in_view), "updated": float(self.updated)},
        )
