"""The example profile documents every link/timesync/telemetry key with its default."""

from __future__ import annotations

from pathlib import Path

import pytest

from payload_app.config import load_config
from payload_app.mavlink.settings import LinkSettings, TelemetrySettings, TimeSyncSettings
from payload_app.settings_base import Settings
from payload_app.tomlcompat import tomllib

CONFIG = Path(__file__).resolve().parents[2] / "config"
OPTIONAL_UNSET = {"signing_key_file", "tlog_file"}  # documented as commented-out lines


@pytest.mark.parametrize(
    ("section", "model"), [("link", LinkSettings), ("timesync", TimeSyncSettings), ("telemetry", TelemetrySettings)]
)
def test_example_documents_every_key_with_its_default(section: str, model: type[Settings]) -> None:
    text = (CONFIG / "payload.example.toml").read_text()
    table = tomllib.loads(text)[section]
    defaults = model().model_dump()
    missing = set(defaults) - set(table) - OPTIONAL_UNSET
    assert not missing, f"[{section}] lacks {sorted(missing)}"
    for key in OPTIONAL_UNSET & set(defaults):
        assert f"# {key} = " in text
    parsed = model.model_validate(table).model_dump()
    assert parsed == defaults


def test_shipped_profiles_load() -> None:
    for name in ("payload.example.toml", "sitl.toml"):
        cfg = load_config(CONFIG / name, environ={})
        assert cfg.link.dialect == "payload_app"
