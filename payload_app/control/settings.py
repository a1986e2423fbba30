"""Settings of mission control: camera protocol, commands, parameters."""

from __future__ import annotations

from pydantic import Field

from payload_app.settings_base import Settings


class ControlSettings(Settings):
    detection_enabled_at_start: bool = False
    min_confidence: float = Field(0.5, ge=0, le=1)
    track_confirm_hits: int = Field(3, ge=1, le=50)
