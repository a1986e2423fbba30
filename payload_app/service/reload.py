"""SIGHUP: which settings can change while flying, and applying them.

Live-safe: the log level and the detector score threshold (read on every call). Parameters a
ground station can set (detection on/off, minimum confidence, report rate...) change live
through the PARAM protocol instead. Everything else (link URL, sensors, model, camera model)
needs a restart: it is reported, not applied, so a typo in the field never takes down a
running payload.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from payload_app.config import PayloadConfig

if TYPE_CHECKING:
    from payload_app.service.supervisor import PayloadService

LIVE_KEYS = ("service.log_level", "detector.score_threshold")
"""Dotted keys applied on SIGHUP; every other changed key is listed as needing a restart."""


def changed_keys(old: PayloadConfig, new: PayloadConfig) -> list[str]:
    """Dotted paths of the leaf settings that differ between two configs."""

    def leaves(prefix: str, value: object) -> dict[str, object]:
        if isinstance(value, dict):
            out: dict[str, object] = {}
            for key, sub in value.items():
                out.update(leaves(f"{prefix}.{key}" if prefix else str(key), sub))
            return out
        return {prefix: value}

    a, b = leaves("", old.model_dump(mode="json")), leaves("", new.model_dump(mode="json"))
    return sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))


def apply_reload(service: PayloadService, new: PayloadConfig) -> tuple[list[str], list[str]]:
    """Apply the live-safe changes of ``new``; returns (applied, needing a restart)."""
    changed = changed_keys(service.cfg, new)
    applied = [k for k in changed if k in LIVE_KEYS]
    if "service.log_level" in applied:
        logging.getLogger().setLevel(new.service.log_level)
    if "detector.score_threshold" in applied:
        runtime = service.detector.runtime
        runtime.settings = runtime.settings.model_copy(update={"score_threshold": new.detector.score_threshold})
    return applied, [k for k in changed if k not in LIVE_KEYS]


def reloaded_config(old: PayloadConfig, new: PayloadConfig, applied: list[str]) -> PayloadConfig:
    """``old`` with the ``applied`` dotted keys taken from ``new`` (what runs after a reload)."""
    sections: dict[str, dict[str, object]] = {}
    for key in applied:
        section, name = key.split(".", 1)
        sections.setdefault(section, {})[name] = getattr(getattr(new, section), name)
    return old.model_copy(update={
        section: getattr(old, section).model_copy(update=values) for section, values in sections.items()
    })
