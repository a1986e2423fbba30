"""Where the simulator finds the repository's shipped profiles and scenarios (a light module:
the ``sitl`` command-line parser reads these defaults without importing the mission)."""

from __future__ import annotations

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = REPO_ROOT / "config" / "scenarios" / "field.toml"
"""The demo mission's scenario: the field-grade error budget (``ideal.toml`` keeps the error-free world)."""
DEFAULT_CONFIG = REPO_ROOT / "config" / "sitl.toml"
"""The SITL payload profile."""
