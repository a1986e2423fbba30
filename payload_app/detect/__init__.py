"""The tri-modal fused vehicle detector (models, checkpoints, runtime, export).

Public entry points: :func:`build_detector`, :class:`ModelConfig`, :func:`save_checkpoint`,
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

import importlib
from typing import TYPE_CHECKING, Any

# The names below are loaded on first use (PEP 562): importing ``payload_app.detect.settings``
# (the ``[detector]`` section, read by every command that loads a profile) must not import torch.
_EXPORTS: dict[str, str] = {
    "CheckpointError": "payload_app.detect.checkpoint",
    "LoadedCheckpoint": "payload_app.detect.checkpoint",
    "Normalization": "payload_app.detect.checkpoint",
    "load_checkpoint": "payload_app.detect.checkpoint",
    "save_checkpoint": "payload_app.detect.checkpoint",
    "ModelConfig": "payload_app.detect.model_config",
    "ModelConfigError": "payload_app.detect.model_config",
    "FUSIONS": "payload_app.detect.fusion",
    "register_fusion": "payload_app.detect.fusion",
    "TriModalFasterRCNN": "payload_app.detect.model",
    "build_detector": "payload_app.detect.model",
    "build_from_config": "payload_app.detect.model",
}

if TYPE_CHECKING:
    from payload_app.detect.checkpoint import (
        CheckpointError,
        LoadedCheckpoint,
        Normalization,
        load_checkpoint,
        save_checkpoint,
    )
    from payload_app.detect.fusion import FUSIONS, register_fusion
    from payload_app.detect.model import TriModalFasterRCNN, build_detector, build_from_config
    from payload_app.detect.model_config import ModelConfig, ModelConfigError


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


__all__ = [
    "FUSIONS",
    "CheckpointError",
    "LoadedCheckpoint",
    "ModelConfig",
    "ModelConfigError",
    "Normalization",
    "TriModalFasterRCNN",
    "build_detector",
    "build_from_config",
    "load_checkpoint",
    "register_fusion",
    "save_checkpoint",
]
