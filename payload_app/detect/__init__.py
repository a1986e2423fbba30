"""The tri-modal fused vehicle detector (models, checkpoints, runtime, export).

Public entry points: :func:`build_detector`, :class:`DetectorConfig`, :func:`save_checkpoint`,
:func:`load_checkpoint`, the fusion registry (:data:`FUSIONS`, :func:`register_fusion`); the
payload's inference worker is :class:`payload_app.detect.runtime.DetectorRuntime`.

Two forms of the model exist where the paper's text and the authors' code differ
(``form=``): ``reference`` (default) reproduces the published code's structure, which is what
the paper's numbers were measured with (its parameter counts match Table 1 to 0.01 %);
``paper`` follows the equations as written (multiplicative MAGE gating, token softmax
cross-attention in BiTE, fused maps replacing both streams), about 1.4x the CPU time of B0
because its attention is quadratic in the number of tokens.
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
