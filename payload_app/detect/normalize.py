"""Input normalization and modality masking of the 5-channel detector input.

Channels: RGB 0-2, thermal 3, event 4, float in [0, 1]. RGB uses ImageNet statistics;
thermal and event default to mean 0.5 / std 0.5 until the training split's statistics are
set (``model.set_normalization``). An absent modality's channels are exactly zero *after*
normalization, in training and inference alike.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from payload_app.types import Modality

IMAGENET_MEAN: tuple[float, float, float] = (0.485, 0.456, 0.406)
IMAGENET_STD: tuple[float, float, float] = (0.229, 0.224, 0.225)
DEFAULT_MEAN5: tuple[float, ...] = (*IMAGENET_MEAN, 0.5, 0.5)
DEFAULT_STD5: tuple[float, ...] = (*IMAGENET_STD, 0.5, 0.5)

MODALITY_CHANNELS: dict[Modality, tuple[int, ...]] = {
    Modality.RGB: (0, 1, 2),
    Modality.THERMAL: (3,),
    Modality.EVENT: (4,),
}


def check_mean_std(mean5: Sequence[float], std5: Sequence[float]) -> tuple[list[float], list[float]]:
    """Validate 5 means and 5 positive standard deviations; returns them as float lists."""
    mean, std = [float(m) for m in mean5], [float(s) for s in std5]
    if len(mean) != 5 or len(std) != 5:
        raise ValueError(f"normalization needs 5 means and 5 stds (R, G, B, T, E), got {len(mean)} and {len(std)}")
    if not all(s > 0 for s in std):
        raise ValueError(f"normalization stds must be > 0, got {std}")
    return mean, std


def channel_keep(modalities: Modality) -> list[bool]:
    """Per-channel presence (5 bools) for a modality bit set."""
    keep = [False] * 5
    for modality, channels in MODALITY_CHANNELS.items():
        if modality in modalities:
            for c in channels:
                keep[c] = True
    return keep


def mask_absent(image: Tensor, keep: Sequence[bool], mean5: Tensor) -> Tensor:
    """(5, H, W) image with absent channels set to their mean, i.e. exactly 0 once normalized."""
    if all(keep):
        return image
    keep_t = torch.tensor(list(keep), device=image.device)[:, None, None]
    return torch.where(keep_t, image, mean5.to(image.dtype)[:, None, None].expand_as(image))
