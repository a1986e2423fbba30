"""Settings of the synthetic world and renderer (the ``[world]`` section of a scenario file)."""

from __future__ import annotations

from pydantic import Field

from payload_app.settings_base import Settings


class WorldSettings(Settings):
    seed: int = 0
    size_m: float = Field(1000.0, gt=0)
