"""Settings of the ground-plane tracker (the ``[tracker]`` section)."""

from __future__ import annotations

from pydantic import Field, model_validator

from payload_app.settings_base import Settings


class TrackerSettings(Settings):
    """Constant-velocity Kalman tracking in local NED metres; times in seconds, scores in [0, 1]."""

    # Motion model.
    accel_sigma_m_s2: float = Field(1.5, gt=0)
    """White-noise acceleration (1-sigma) of the constant-velocity model."""
    coast_accel_sigma_m_s2: float | None = Field(None, gt=0)
    """White-noise acceleration of the PUBLIC covariance of a coasting track (None: ``accel_sigma_m_s2``).
    The filter keeps ``accel_sigma_m_s2`` for its gates; a coasting track's reported h_acc is its
    position covariance predicted from the last update with this one: a vehicle that stops at a
    queue or turns at a crossing while it is not seen leaves the constant-velocity prediction
    faster than the gating noise says, and a track that lost its detection is more often one
    that was already off."""
    init_speed_sigma_m_s: float = Field(10.0, gt=0)
    """Velocity uncertainty (1-sigma) of a new track."""
    min_meas_sigma_m: float = Field(0.3, ge=0)
    """Floor added (in quadrature) to every measurement's horizontal sigma."""

    # Association.
    gate_probability: float = Field(0.999, gt=0.5, lt=1.0)
    """Mahalanobis gate: chi-square quantile with 2 degrees of freedom (0.999 -> 13.8)."""
    gate_max_distance_m: float = Field(40.0, gt=0)
    """Hard bound on the pairing distance, so a long-coasting track's wide gate cannot grab
    vehicles far away."""
    high_score: float = Field(0.5, ge=0, le=1)
    """First-pass detections (and the only ones that start tracks) score at least this."""
    low_score: float = Field(0.1, ge=0, le=1)
    """Second-pass detections (ByteTrack): low_score <= score < high_score, matched to leftovers."""

    # Lifecycle.
    confirm_hits: int = Field(3, ge=1, le=50)
    """A tentative track is confirmed after this many associated detections; the default of the
    ground-station parameter ``TRK_CONFIRM_HITS``."""
    tentative_max_misses: int = Field(1, ge=1)
    """A tentative track is dropped after this many in-view misses."""
    min_misses: int = Field(3, ge=1)
    """A confirmed track is deleted only after at least this many consecutive in-view misses ..."""
    miss_timeout_s: float = Field(3.0, gt=0)
    """... and this long without a detection while in view (frame-rate independent)."""
    coast_timeout_s: float = Field(15.0, gt=0)
    """Tracks predicted outside the camera footprint coast this long (no misses counted)."""
    max_tracks: int = Field(500, ge=1)
    """Births beyond this many live tracks are refused (protects the update time)."""

    @model_validator(mode="after")
    def _scores_ordered(self) -> TrackerSettings:
        if self.low_score > self.high_score:
            raise ValueError(f"low_score = {self.low_score} must not exceed high_score = {self.high_score}")
        return self
