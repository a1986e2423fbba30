"""Base class for every settings model: frozen pydantic v2, unknown keys rejected."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Settings(BaseModel):
    """Frozen settings with ``extra="forbid"``; each stage's settings derive from this."""

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)
