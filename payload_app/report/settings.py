"""Settings of the flight record and the MAVLink report sink."""

from __future__ import annotations

from pydantic import Field

from payload_app.settings_base import Settings


class ReportSettings(Settings):
    report_rate_hz: float = Field(2.0, gt=0, le=50)
    bandwidth_bytes_s: float = Field(2880.0, gt=0)
    """Default: 40 % of a 57.6 kbit/s radio (7200 B/s)."""
