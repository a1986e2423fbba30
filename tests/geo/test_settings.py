"""The shipped profiles document exactly the defaults of the geo and tracker settings."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from payload_app.config import ConfigError, config_from_mapping, load_config
from payload_app.geo.build import build_camera
from payload_app.geo.settings import GeoSettings
from payload_app.tomlcompat import tomllib
from payload_app.track.settings import TrackerSettings

ROOT = Path(__file__).resolve().parents[2]


def test_example_profile_documents_the_defaults() -> None:
    raw = tomllib.loads((ROOT / "config/payload.example.toml").read_text())
    assert GeoSettings(**raw["geo"]) == GeoSettings()
    assert TrackerSettings(**raw["tracker"]) == TrackerSettings()
    text = (ROOT / "config/payload.example.toml").read_text()
    # every key is set to its default, or (an optional key whose default is "unset") shown commented out
    for section, model in (("geo", GeoSettings), ("tracker", TrackerSettings)):
        for key in model.model_fields:
            assert key in raw[section] or f"# {key} =" in text, (section, key)
        assert set(raw[section]) <= set(model.model_fields), section


def test_sitl_profile_camera_is_within_30_deg_of_nadir() -> None:
    cfg = load_config(ROOT / "config/sitl.toml")
    cam = build_camera(cfg.geo)
    assert cam.intrinsics.width_px == 391 and cam.intrinsics.height_px == 301
    assert cam.intrinsics.hfov_deg == pytest.approx(40.0)
    assert -90.0 <= cfg.geo.mount_pitch_deg <= -60.0


def test_explicit_intrinsics_override_hfov() -> None:
    cam = build_camera(GeoSettings(fx_px=400.0, cx_px=190.0))
    k = cam.intrinsics
    assert (k.fx_px, k.fy_px, k.cx_px, k.cy_px) == (400.0, 400.0, 190.0, 150.0)


def test_bad_geo_keys_are_named() -> None:
    with pytest.raises(ConfigError, match=r"geo\.mount_pitch_deg = -120"):
        config_from_mapping({"geo": {"mount_pitch_deg": -120}})
    with pytest.raises(ConfigError, match=r"geo\.hfv_deg: unknown key"):
        config_from_mapping({"geo": {"hfv_deg": 60}})
    with pytest.raises(ValidationError, match="range_sensor"):
        GeoSettings(range_sensor="sometimes")  # type: ignore[arg-type]
