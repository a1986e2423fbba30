"""Settings of the trigger and the three cameras."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from payload_app.settings_base import Settings


class TriggerSettings(Settings):
    mode: Literal["time", "distance", "command"] = "time"
    rate_hz: float = Field(30.0, gt=0, le=120)
    distance_m: float = Field(10.0, gt=0)


class SensorSettings(Settings):
    source: Literal["synthetic", "opencv", "replay"] = "synthetic"
    trigger: TriggerSettings = Field(default_factory=TriggerSettings)
