"""Settings of the camera model and the geolocation."""

from __future__ import annotations

from pydantic import Field

from payload_app.settings_base import Settings


class GeoSettings(Settings):
    max_range_m: float = Field(1500.0, gt=0)
