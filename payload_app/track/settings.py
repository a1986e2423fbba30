"""Settings of the ground-plane tracker."""

from __future__ import annotations

from pydantic import Field

from payload_app.settings_base import Settings


class TrackerSettings(Settings):
    confirm_hits: int = Field(3, ge=1)
