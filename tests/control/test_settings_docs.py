"""The example profile documents every [control] and [report] key with its default."""

from __future__ import annotations

from pathlib import Path

import pytest

from payload_app.control.settings import ControlSettings
from payload_app.report.settings import ReportSettings
from payload_app.settings_base import Settings
from payload_app.tomlcompat import tomllib

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "payload.example.toml"
OPTIONAL_UNSET = {"adsb_mirror_url"}  # documented as a commented-out line


@pytest.mark.parametrize(("section", "model"), [("control", ControlSettings), ("report", ReportSettings)])
def test_example_documents_every_key_with_its_default(section: str, model: type[Settings]) -> None:
    text = EXAMPLE.read_text()
    table = tomllib.loads(text)[section]
    defaults = model()
    missing = set(defaults.model_dump()) - set(table) - OPTIONAL_UNSET
    assert not missing, f"[{section}] lacks {sorted(missing)}"
    for key in OPTIONAL_UNSET & set(defaults.model_dump()):
        assert f"# {key} = " in text
    assert model.model_validate(table).model_dump_json() == defaults.model_dump_json()


def test_bad_values_are_refused_with_the_key_named() -> None:
    with pytest.raises(ValueError, match="statustext_min_interval_s"):
        ControlSettings(statustext_min_interval_s=0.5)  # STATUSTEXT never above 1 Hz
    with pytest.raises(ValueError, match="component_id"):
        ControlSettings(cameras=({"component_id": 7, "model_name": "x"},))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="extra"):
        ReportSettings(bandwith_bytes_s=1.0)  # type: ignore[call-arg]
