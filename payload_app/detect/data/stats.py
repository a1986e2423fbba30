"""Per-channel normalization statistics (paper or published-code convention)."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from payload_app.detect.data.frames import load_image
from payload_app.detect.data.index import DatasetIndex
from payload_app.detect.data.layout import IMAGENET_MEAN_RGB, IMAGENET_STD_RGB

log = logging.getLogger(__name__)


NormalizationMode = Literal["paper", "published_code"]


@dataclass(frozen=True)
class ChannelStats:
    """Per-channel mean and std for 5-channel input scaled to [0, 1] (RGB, thermal, event)."""

    mean5: tuple[float, float, float, float, float]
    std5: tuple[float, float, float, float, float]
    mode: str = "paper"
    frames_used: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"mean5": list(self.mean5), "std5": list(self.std5), "mode": self.mode, "frames_used": self.frames_used}


def compute_channel_stats(
    index: DatasetIndex,
    stems: Sequence[str],
    *,
    mode: NormalizationMode = "paper",
    max_frames: int = 500,
    seed: int = 0,
) -> ChannelStats:
    """Normalization for the model, from the training split only.

    ``"paper"``: ImageNet mean/std for RGB; thermal and event mean/std measured on up to
    ``max_frames`` training frames (values in [0, 1]). ``"published_code"``: the authors' code
    applied mean 0.5, std 0.5 to raw 0-255 thermal/event values, i.e. 0.5/255 on [0, 1].
    """
    if mode == "published_code":
        half = 0.5 / 255.0
        return ChannelStats((*IMAGENET_MEAN_RGB, half, half), (*IMAGENET_STD_RGB, half, half), mode, 0)
    if mode != "paper":
        raise ValueError(f"normalization mode {mode!r}; allowed 'paper' or 'published_code'")
    if not stems:
        raise ValueError("compute_channel_stats: the training split is empty")
    rng = np.random.default_rng(seed)
    chosen = list(stems) if len(stems) <= max_frames else list(rng.choice(list(stems), max_frames, replace=False))
    total = np.zeros(2)
    total_sq = np.zeros(2)
    count = 0
    used = 0
    for stem in chosen:
        try:
            image = load_image(index.records[stem].image_path)
        except (OSError, ValueError, EOFError) as exc:
            log.warning("channel stats: skipping %s: %s", stem, exc)
            continue
        te = image[:, :, 3:5].reshape(-1, 2).astype(np.float64) / 255.0
        total += te.sum(axis=0)
        total_sq += np.square(te).sum(axis=0)
        count += te.shape[0]
        used += 1
    if count == 0:
        raise ValueError("compute_channel_stats: no training frame could be read")
    mean = total / count
    std = np.sqrt(np.maximum(total_sq / count - mean**2, 0.0))
    std = np.maximum(std, 1e-3)  # a constant channel (e.g. a dead sensor) must not divide by 0
    return ChannelStats(
        (*IMAGENET_MEAN_RGB, float(mean[0]), float(mean[1])),
        (*IMAGENET_STD_RGB, float(std[0]), float(std[1])),
        mode,
        used,
    )
