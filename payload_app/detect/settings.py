"""Settings of the detector runtime on the payload."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from payload_app.settings_base import Settings


class DetectorSettings(Settings):
    checkpoint: Path | None = None
    device: str = "cpu"
    score_threshold: float = Field(0.5, ge=0, le=1)
    proposals: int = Field(300, ge=1, le=5000)
