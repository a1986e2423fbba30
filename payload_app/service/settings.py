"""Settings of the payload service (state directory, logging, health)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from payload_app.settings_base import Settings


class ServiceSettings(Settings):
    profile: str = "default"
    state_dir: Path = Path("/var/lib/payload")
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    stop_timeout_s: float = Field(10.0, gt=0)
