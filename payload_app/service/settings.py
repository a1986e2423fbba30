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
    """Bound on a graceful stop (SIGTERM/SIGINT): drain, flush the record, final STATUSTEXT."""
    start_extend_max_s: float = Field(300.0, ge=0, le=3600)
    """While the model loads, start-up may stretch systemd's start timeout (EXTEND_TIMEOUT_USEC) up
    to this many seconds after start, never further: the unit's TimeoutStartSec still bounds a
    start that hangs (the start fails after max(TimeoutStartSec, this)). 0: never extend."""
    inject_hang_after_s: float | None = Field(None, gt=0)
    """Testing only: block the event loop this long after start, to prove the watchdog restarts us."""
