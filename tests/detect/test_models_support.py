"""Support for the detector tests (no tests here): tiny seeded models and random inputs."""

from __future__ import annotations

from typing import Any

import torch

from payload_app.detect import build_detector
from payload_app.detect.model import TriModalFasterRCNN
from payload_app.detect.presets import preset


def tiny_detector(**overrides: Any) -> TriModalFasterRCNN:
    """A ~0.3 M-parameter detector (seeded) for tests; ``overrides`` go to :func:`build_detector`."""
    torch.manual_seed(0)
    return build_detector(**preset("test_tiny", **overrides))


def random_images(count: int = 1, height: int = 64, width: int = 96, seed: int = 0) -> list[torch.Tensor]:
    """``count`` (5, height, width) float images in [0, 1]."""
    gen = torch.Generator().manual_seed(seed)
    return [torch.rand(5, height, width, generator=gen) for _ in range(count)]


def one_box_targets(count: int = 1) -> list[dict[str, torch.Tensor]]:
    return [{"boxes": torch.tensor([[10.0, 12.0, 40.0, 44.0]]), "labels": torch.tensor([1])} for _ in range(count)]
