"""SIGHUP: which settings can change while flying, and applying them.

Live-safe: the log level and the detector score threshold. The threshold is the default of the
ground-station parameter ``DET_MIN_CONF``: a reload changes it unless a ground station has set
that parameter (its value wins, as at start). Parameters a ground station can set (detection
on/off, score floor, report rate...) change live through the PARAM protocol. Everything else
(link URL, sensors, model, camera model) needs a restart: it is reported, not applied, so a
typo in the field never takes down a running payload.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from payload_app.config import PayloadConfig
from payload_app.control.parameters import PARAM_MIN_CONFIDENCE

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from payload_app.service.payload_service import PayloadService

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
        in_force = service.params.set_default(PARAM_MIN_CONFIDENCE, new.detector.score_threshold)
        if service.params.overridden(PARAM_MIN_CONFIDENCE):
            log.info("detector.score_threshold %g: %s = %g set by the ground station stays in force",
                     new.detector.score_threshold, PARAM_MIN_CONFIDENCE, in_force)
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
