"""Settings of the flight record and the MAVLink report sink."""

from __future__ import annotations

from pydantic import Field, field_validator

from payload_app.settings_base import Settings


class ReportSettings(Settings):
    """Reports over MAVLink, their bandwidth budget, the optional ADS-B mirror and the flight record."""

    report_rate_hz: float = Field(2.0, gt=0, le=50)
    """How often each confirmed track is re-reported (PAYLOAD_TRACK_REPORT), per track, Hz; the
    default of the ``RPT_RATE_HZ`` parameter."""
    max_coast_h_acc_m: float = Field(6.0, gt=0)
    """A coasting track (no detection) is reported only while its h_acc (1-sigma horizontal, m:
    the predicted filter covariance plus the geolocation error) stays within this; then it is
    reported lost once and dropped. 6 m keeps the 95 % radius (2.45 h_acc) near 15 m: about
    2.5-3 s of coasting for a vehicle that may brake or turn (1.5 m/s^2)."""
    coast_report_rate_hz: float = Field(1.0, gt=0, le=50)
    """How often a coasting track is re-reported, per track, Hz (at most ``report_rate_hz``): a
    prediction carries no new measurement; the change to coasting is reported at once."""
    coast_in_view: bool = False
    """Report coasting tracks that are predicted inside the camera view (not detected although
    looked at). Off: they are held, their last report standing, until detected again, out of view
    (then reported coasting) or lost. In view, a missing detection more often means a track that
    is already off its vehicle (errors of 10-20 m) than a vehicle that hid. Lockstep field
    scenario (4 Hz, seeds 0 / 1, config/sitl.toml): such reports are 50-57 of 185-190 coasting
    ones; holding them takes the coasting 2.45 h_acc calibration from 0.85 / 0.79 to 0.92 / 0.86
    and the coasting share from 0.19 to 0.14, at the same recall and purity. Only
    PAYLOAD_TRACK_REPORT waits: the primary track and the mirror keep such a track."""
    bandwidth_bytes_s: float = Field(2880.0, gt=0)
    """Everything the payload sends must fit this; default 40 % of a 57.6 kbit/s radio (7200 B/s)."""
    burst_bytes: float = Field(1200.0, gt=0)
    """Token-bucket depth: the largest burst the budget lets through at once, bytes."""
    reserved_bytes_s: float = Field(240.0, ge=0)
    """Share of the budget kept for the link's own traffic, bytes/s: 4 signed heartbeats (136 B/s), one
    STATUSTEXT a second (79 B/s), ACKs and parameters."""
    primary_track_rate_hz: float = Field(1.0, gt=0, le=20)
    """Rate of CAMERA_TRACKING_GEO_STATUS / CAMERA_TRACKING_IMAGE_STATUS for the primary track."""
    fov_status_rate_hz: float = Field(0.5, ge=0, le=10)
    """Rate of CAMERA_FOV_STATUS (0 disables it)."""
    camera_component_id: int = Field(100, ge=1, le=255)
    """Component id the camera reports (263, 271, 275, 276) are sent from."""
    adsb_mirror_enabled: bool = False
    """Mirror tracks as ADSB_VEHICLE (SIMULATED flag, private ICAO range) on ``adsb_mirror_url``;
    the default of the ``ADSB_MIRROR`` parameter (a ground station's change persists and wins)."""
    adsb_mirror_url: str | None = None
    """GCS-only endpoint for the ADS-B mirror (``udpout:HOST:PORT``); never the autopilot link."""
    adsb_icao_base: int = Field(0xF00000, ge=0xF00000, le=0xFFF000)
    """First ICAO address of the private range; track ``i`` uses ``base + i % 4096``."""
    store_batch_rows: int = Field(256, ge=1, le=100_000)
    """Rows per SQLite transaction of the flight-record writer thread."""
    store_flush_interval_s: float = Field(0.5, gt=0, le=60)
    """Longest time a queued row waits before its transaction commits, seconds."""
    store_queue_size: int = Field(100_000, ge=100)
    """Bound of the writer queue; rows beyond it are dropped and counted."""

    @field_validator("adsb_mirror_url")
    @classmethod
    def _url_shape(cls, value: str | None) -> str | None:
        if value is None:
            return value
        from payload_app.mavlink.urls import parse_url

        try:
            network = parse_url(value).kind in ("udpout", "udpin", "tcp")
        except ValueError:
            network = False
        if not network:
            raise ValueError("allowed forms udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT")
        return value
