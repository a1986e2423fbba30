"""Detector checkpoints: one ``torch.save`` file holding only tensors and primitive containers.

Layout (a dict): ``format`` (:data:`CHECKPOINT_FORMAT`), ``version``, ``config``
(:meth:`ModelConfig.to_dict`), ``state_dict``, ``normalization`` (``{"mean": [5], "std":
[5]}``), ``metrics`` (str -> float) and ``extra`` (user data of primitives). It is read with
``torch.load(weights_only=True)``, so loading never executes code from the file; every problem
(missing, corrupt, foreign or incompatible file) raises :class:`CheckpointError` naming the
file and the reason.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from payload_app.detect.model import TriModalFasterRCNN, build_from_config
from payload_app.detect.model_config import ModelConfig, ModelConfigError
from payload_app.detect.normalize import check_mean_std

CHECKPOINT_FORMAT = "payload_app.detector"
CHECKPOINT_VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used; the message names the file and why."""


@dataclass(frozen=True)
class Normalization:
    """Per-channel mean and std (R, G, B, T, E) applied to [0, 1] inputs."""

    mean: tuple[float, ...]
    std: tuple[float, ...]


@dataclass(frozen=True, eq=False)
class LoadedCheckpoint:
    """What :func:`load_checkpoint` returns; ``model`` is in eval mode with weights loaded."""

    model: TriModalFasterRCNN
    config: ModelConfig
    normalization: Normalization
    metrics: dict[str, float] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)


NormalizationLike = Normalization | Mapping[str, Sequence[float]] | Sequence[Sequence[float]]


def _as_normalization(value: NormalizationLike) -> Normalization:
    mean: Sequence[float]
    std: Sequence[float]
    if isinstance(value, Normalization):
        mean, std = value.mean, value.std
    elif isinstance(value, Mapping):
        mean, std = value["mean"], value["std"]
    else:
        mean, std = value
    m, s = check_mean_std(mean, std)
    return Normalization(tuple(m), tuple(s))


def save_checkpoint(
    path: str | Path,
    model: TriModalFasterRCNN,
    config: ModelConfig,
    *,
    normalization: NormalizationLike,
    metrics: Mapping[str, float] | None = None,
    extra: Mapping[str, Any] | None = None,
    half: bool = False,
) -> Path:
    """Write ``model``'s weights with its config and normalization to ``path`` (atomically).

    ``half=True`` stores floating-point weights as fp16 (half the file, e.g. for shipping a model
    in a repository); :func:`load_checkpoint` loads them into the fp32 model unchanged in shape.

    ``normalization`` is a :class:`Normalization`, ``{"mean": [5], "std": [5]}`` or
    ``(mean5, std5)``; it is also set on the model so the two always agree. ``extra`` must hold
    only primitives, lists, dicts and tensors.
    """
    norm = _as_normalization(normalization)
    model.set_normalization(norm.mean, norm.std)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "config": config.to_dict(),
        "state_dict": {k: _stored(v, half) for k, v in model.state_dict().items()},
        "normalization": {"mean": list(norm.mean), "std": list(norm.std)},
        "metrics": {str(k): float(v) for k, v in (metrics or {}).items()},
        "extra": dict(extra or {}),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)
    return path


def _stored(tensor: torch.Tensor, half: bool) -> torch.Tensor:
    tensor = tensor.detach().cpu()
    return tensor.half() if half and tensor.is_floating_point() else tensor


def compact_checkpoint(src: str | Path, dst: str | Path) -> Path:
    """Rewrite a checkpoint with fp16 weights (same config, normalization, metrics, extra)."""
    loaded = load_checkpoint(src)
    return save_checkpoint(dst, loaded.model, loaded.config, normalization=loaded.normalization,
                           metrics=loaded.metrics, extra=loaded.extra, half=True)


def _read(path: Path, map_location: str | torch.device) -> dict[str, Any]:
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many kinds (pickle, zip, runtime) for bad files
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a payload_app detector checkpoint (format {CHECKPOINT_FORMAT!r} expected)")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {payload.get('version')!r} is not supported (expected {CHECKPOINT_VERSION})"
        )
    missing = [k for k in ("config", "state_dict", "normalization") if k not in payload]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {', '.join(missing)}")
    return payload


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> LoadedCheckpoint:
    """Read a checkpoint written by :func:`save_checkpoint` and rebuild its model (eval mode)."""
    path = Path(path)
    payload = _read(path, map_location)
    try:
        config = ModelConfig.from_dict(payload["config"])
        normalization = _as_normalization(payload["normalization"])
    except (ModelConfigError, ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{path}: incompatible checkpoint: {exc}") from None
    model = build_from_config(config)
    result = model.load_state_dict(payload["state_dict"], strict=False)
    if result.missing_keys or result.unexpected_keys:
        raise CheckpointError(
            f"{path}: weights do not match the stored config: missing {result.missing_keys[:5]}"
            f" unexpected {result.unexpected_keys[:5]}"
        )
    model.set_normalization(normalization.mean, normalization.std)
    model.to(map_location).eval()
    return LoadedCheckpoint(
        model=model,
        config=config,
        normalization=normalization,
        metrics=dict(payload.get("metrics") or {}),
        extra=dict(payload.get("extra") or {}),
    )
