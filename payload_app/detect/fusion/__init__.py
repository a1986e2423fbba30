"""Fusion operators, one module each, collected in one registry (:data:`FUSIONS`).

Importing this package registers ``mage_bite``, ``mage``, ``bite``, ``cssa`` and ``gaff``.
"""

from __future__ import annotations

from payload_app.detect.fusion import bite, cssa, gaff, mage, mage_bite
from payload_app.detect.fusion.base import FORMS, FusionBlock
from payload_app.detect.fusion.registry import FUSIONS, build_fusion, register_fusion

__all__ = [
    "FORMS",
    "FUSIONS",
    "FusionBlock",
    "bite",
    "build_fusion",
    "cssa",
    "gaff",
    "mage",
    "mage_bite",
    "register_fusion",
]
