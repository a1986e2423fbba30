"""The tri-modal fused vehicle detector (models, checkpoints, runtime, export).

Public entry points: :func:`build_detector`, :class:`DetectorConfig`, :func:`save_checkpoint`,
:func:`load_checkpoint`, the fusion registry (:data:`FUSIONS`, :func:`register_fusion`).
"""

from __future__ import annotations

from payload_app.detect.checkpoint import (
    CheckpointError,
    LoadedCheckpoint,
    Normalization,
    load_checkpoint,
    save_checkpoint,
)
from payload_app.detect.config import DetectorConfig, DetectorConfigError
from payload_app.detect.fusion import FUSIONS, register_fusion
from payload_app.detect.model import TriModalFasterRCNN, build_detector, build_from_config

__all__ = [
    "FUSIONS",
    "CheckpointError",
    "DetectorConfig",
    "DetectorConfigError",
    "LoadedCheckpoint",
    "Normalization",
    "TriModalFasterRCNN",
    "build_detector",
    "build_from_config",
    "load_checkpoint",
    "register_fusion",
    "save_checkpoint",
]
