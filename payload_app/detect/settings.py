"""Settings of the detector runtime on the payload (``[detector]`` in the TOML profile)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator

from payload_app.settings_base import Settings


class DetectorSettings(Settings):
    """How the payload runs its detector (see :class:`payload_app.detect.runtime.DetectorRuntime`).

    The proposal defaults (500 before NMS, 100 after) make MiT-B0 1.7x faster than the
    training-time 1000/1000 (``payload-app bench detector`` on 2 shared cores: 0.40 s vs 0.68 s
    per frame; single-threaded CPU time 0.38 s vs 0.67 s), mostly in the RoI head; a frame of
    the common plane holds a few dozen vehicles at most. Check the accuracy of a trained
    checkpoint at these budgets with ``payload-app detector proposals``.
    """

    checkpoint: Path | None = None
    """Detector checkpoint (``save_checkpoint`` format). Required unless ``untrained_preset`` is set."""
    untrained_preset: str | None = None
    """Build this preset with random weights when no checkpoint is given (smoke tests only)."""
    engine: Literal["torch", "onnxruntime"] = "torch"
    """``torch`` (eager; CPU or CUDA) or ``onnxruntime`` (CPU; the model is exported to ONNX at
    start-up with these settings' proposal count and threshold baked in). At one thread the
    SITL demo model took 75 ms CPU per frame against torch's 91 ms with the same detections
    (boxes within 1e-4 px; ``config/sitl.toml`` uses it); export adds ~5 s to start-up. torch
    stays the default (CUDA, and no export step)."""
    device: str = "auto"
    """``auto`` (CUDA when available), ``cpu``, ``cuda`` or ``cuda:N``."""
    half_precision: bool = True
    """fp16 autocast on CUDA (ignored on CPU)."""
    score_threshold: float = Field(0.1, ge=0, le=1)
    """Score floor: detections scoring below this are dropped. At most ``[tracker] low_score``
    (checked), so the tracker's second pass gets its ``[low_score, high_score)`` input; tracks
    start only from ``high_score``. The default of the ground-station parameter ``DET_MIN_CONF``."""
    proposals: int = Field(100, ge=1, le=5000)
    """RPN proposals kept after NMS per image (test time)."""
    pre_nms_proposals: int = Field(500, ge=1, le=10000)
    """RPN proposals per FPN level before NMS (test time)."""
    max_detections: int = Field(100, ge=1, le=1000)
    """Detections per frame at most."""
    channels_last: bool = True
    """Convert the conv weights (FPN, RPN, patch embeddings) to channels-last memory format:
    about 13 % less CPU time per frame for MiT-B0 (oneDNN convolutions); same results."""
    threads: int | None = Field(None, ge=1, le=256)
    """Intra-op threads of the engine (torch's, or onnxruntime's session; None: the engine's
    default, one per core). Use 1 on a CPU shared with other busy processes: on 2 cores beside
    the SITL renderer a 2-thread torch pool ran 10x slower than one thread (1.06 s vs 0.11 s)."""
    warmup_runs: int = Field(2, ge=0, le=50)
    """Inference runs on a blank frame at start-up (first-call allocation and kernel selection)."""

    @field_validator("device")
    @classmethod
    def _valid_device(cls, value: str) -> str:
        ok = value in ("auto", "cpu", "cuda") or (value.startswith("cuda:") and value[5:].isdigit())
        if not ok:
            raise ValueError(f"device must be auto, cpu, cuda or cuda:N, got {value!r}")
        return value
