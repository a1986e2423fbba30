"""Configuration: TOML profiles validated by frozen pydantic models, with env overrides.

Each stage owns its settings model (``payload_app/<stage>/settings.py``); :class:`PayloadConfig`
only composes them. Loading order: model defaults, then the TOML file, then environment
variables ``PAYLOAD_<SECTION>__<KEY>[__<SUBKEY>...]`` (values parsed as TOML literals when they
parse, else taken as strings). Any problem raises :class:`ConfigError` carrying one line per
problem: ``file: key.path = value: what is allowed``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import Field, model_validator

from payload_app.companion.settings import CompanionSettings
from payload_app.control.settings import ControlSettings
from payload_app.detect.settings import DetectorSettings
from payload_app.geo.settings import GeoSettings
from payload_app.mavlink.settings import LinkSettings, TelemetrySettings, TimeSyncSettings
from payload_app.report.settings import ReportSettings
from payload_app.sensors.settings import SensorSettings
from payload_app.service.settings import ServiceSettings
from payload_app.settings_base import Settings, SettingsError, cross_check_error, read_toml, validate_mapping
from payload_app.tomlcompat import tomllib
from payload_app.track.settings import TrackerSettings

ENV_PREFIX = "PAYLOAD_"


class PayloadConfig(Settings):
    """The whole payload configuration: one section per stage."""

    service: ServiceSettings = Field(default_factory=ServiceSettings)
    link: LinkSettings = Field(default_factory=LinkSettings)
    timesync: TimeSyncSettings = Field(default_factory=TimeSyncSettings)
    telemetry: TelemetrySettings = Field(default_factory=TelemetrySettings)
    sensors: SensorSettings = Field(default_factory=SensorSettings)
    detector: DetectorSettings = Field(default_factory=DetectorSettings)
    geo: GeoSettings = Field(default_factory=GeoSettings)
    tracker: TrackerSettings = Field(default_factory=TrackerSettings)
    control: ControlSettings = Field(default_factory=ControlSettings)
    report: ReportSettings = Field(default_factory=ReportSettings)
    companion: CompanionSettings = Field(default_factory=CompanionSettings)

    @model_validator(mode="after")
    def _sections_agree(self) -> PayloadConfig:
        """Contradictions between sections are configuration errors (``check-config`` exit 2)."""
        problems = cross_section_problems(self)
        if problems:
            raise cross_check_error(problems)
        return self


def cross_section_problems(cfg: PayloadConfig) -> list[str]:
    """``key.path = value: reason`` for each value that contradicts another section's."""
    problems: list[str] = []
    det, trk, link, rep = cfg.detector, cfg.tracker, cfg.link, cfg.report
    if det.score_threshold > trk.low_score:
        problems.append(
            f"detector.score_threshold = {det.score_threshold!r}: above tracker.low_score = {trk.low_score!r}, so "
            "the tracker's low-score pass gets no input; lower it or raise tracker.low_score")
    cameras = sorted(c.component_id for c in cfg.control.cameras)
    if not set(cameras) <= set(link.camera_component_ids):
        problems.append(
            f"control.cameras = {cameras}: component ids not in link.camera_component_ids = "
            f"{list(link.camera_component_ids)} (the link heartbeats for each camera)")
    if rep.camera_component_id not in link.camera_component_ids:
        problems.append(
            f"report.camera_component_id = {rep.camera_component_id!r}: not in link.camera_component_ids = "
            f"{list(link.camera_component_ids)}")
    if rep.adsb_mirror_enabled and rep.adsb_mirror_url is None:
        problems.append("report.adsb_mirror_enabled = True: needs report.adsb_mirror_url (a GCS-only endpoint)")
    if rep.adsb_mirror_url is not None:
        from payload_app.report.adsb_mirror import check_mirror_endpoint

        try:
            check_mirror_endpoint(rep.adsb_mirror_url, link.url)
        except ValueError as exc:
            problems.append(f"report.adsb_mirror_url = {rep.adsb_mirror_url!r}: {exc}")
    problems += supervisor_camera_clashes(cfg)
    return problems


def supervisor_camera_clashes(cfg: PayloadConfig) -> list[str]:
    """The supervisor's component id (``link``) must be no section's camera component id."""
    cameras = {
        "link.camera_component_ids": set(cfg.link.camera_component_ids),
        "control.cameras": {c.component_id for c in cfg.control.cameras},
        "report.camera_component_id": {cfg.report.camera_component_id},
    }
    supervisor = cfg.link.supervisor_component_id
    where = [name for name, ids in cameras.items() if supervisor in ids]
    if not where:
        return []
    return [f"link.supervisor_component_id = {supervisor}: also a camera component id ({', '.join(where)})"]


class ConfigError(SettingsError):
    """Invalid configuration; ``problems`` holds one human-readable line per problem."""


def _parse_env_value(raw: str) -> Any:
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def env_overrides(environ: Mapping[str, str]) -> dict[str, Any]:
    """Nested dict from ``PAYLOAD_SECTION__KEY=value`` variables (names lower-cased)."""
    out: dict[str, Any] = {}
    for name, raw in environ.items():
        if not name.startswith(ENV_PREFIX) or "__" not in name:
            continue
        path = [p.lower() for p in name[len(ENV_PREFIX) :].split("__")]
        node = out
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                break
        else:
            node[path[-1]] = _parse_env_value(raw)
    return out


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def config_from_mapping(data: Mapping[str, Any], source: str = "<config>") -> PayloadConfig:
    return validate_mapping(PayloadConfig, data, source, ConfigError)


def load_config(path: str | Path | None, environ: Mapping[str, str] | None = None) -> PayloadConfig:
    """Load and validate a profile; ``path=None`` means defaults plus environment only."""
    data: dict[str, Any] = {}
    source = "<defaults>"
    if path is not None:
        source = str(path)
        data = read_toml(path, ConfigError)
    overrides = env_overrides(os.environ if environ is None else environ)
    if overrides:
        data = _merge(data, overrides)
        source = f"{source} (+env)"
    return config_from_mapping(data, source)
