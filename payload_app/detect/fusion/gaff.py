"""GAFF: Guided Attentive Feature Fusion (higher-capacity fusion ablation).

1. Intra-modality: squeeze-excitation per stream (GAP -> 1x1 C -> C/r -> ReLU -> 1x1 -> C ->
   sigmoid), ``se_ratio`` r in {4, 8}.
2. Inter-modality guidance from the raw concat ``z`` (B, 2C, H, W): per-channel maps
   ``g_{b->a}``, ``g_{a->b}`` (B, C, H, W) in [0, 1], from two 1x1 convs 2C -> C
   (``guidance="separate"``) or one shared 1x1 conv 2C -> 2C (``guidance="shared"``); residual
   injection ``a' = SE(a) + g_{b->a} * b`` and ``b' = SE(b) + g_{a->b} * a``.
3. Merge of ``[a' || b']``: ``merge="direct"`` 1x1 2C -> C + BN, or ``merge="bottleneck"``
   1x1 2C -> C + BN + ReLU -> 1x1 C -> C + BN.

``(a', b')`` are the rectified streams passed to the next stage.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from payload_app.detect.fusion.base import FusionBlock, check_pair, merge_direct
from payload_app.detect.fusion.registry import register_fusion

SE_RATIOS = (4, 8)
GUIDANCE = ("separate", "shared")
MERGES = ("direct", "bottleneck")


class SqueezeExcite(nn.Module):
    """Channel recalibration ``x * sigmoid(MLP(GAP(x)))`` of a (B, C, H, W) map."""

    def __init__(self, channels: int, ratio: int) -> None:
        super().__init__()
        hidden = max(1, channels // ratio)
        self.mlp = nn.Sequential(
            nn.Conv2d(channels, hidden, 1), nn.ReLU(inplace=True), nn.Conv2d(hidden, channels, 1)
        )

    def forward(self, x: Tensor) -> Tensor:
        return x * torch.sigmoid(self.mlp(x.mean(dim=(2, 3), keepdim=True)))


class Guidance(nn.Module):
    """Concat (B, 2C, H, W) -> directional guidance maps ``(g_{b->a}, g_{a->b})``, each (B, C, H, W)."""

    def __init__(self, channels: int, shared: bool) -> None:
        super().__init__()
        self.shared = shared
        if shared:
            self.conv = nn.Conv2d(2 * channels, 2 * channels, 1)
        else:
            self.to_a = nn.Conv2d(2 * channels, channels, 1)
            self.to_b = nn.Conv2d(2 * channels, channels, 1)

    def forward(self, z: Tensor) -> tuple[Tensor, Tensor]:
        if self.shared:
            g_a, g_b = torch.sigmoid(self.conv(z)).chunk(2, dim=1)
            return g_a, g_b
        return torch.sigmoid(self.to_a(z)), torch.sigmoid(self.to_b(z))


def _merge(channels: int, kind: str) -> nn.Sequential:
    if kind == "direct":
        return merge_direct(channels)
    return nn.Sequential(
        nn.Conv2d(2 * channels, channels, 1, bias=False),
        nn.BatchNorm2d(channels),
        nn.ReLU(inplace=True),
        nn.Conv2d(channels, channels, 1, bias=False),
        nn.BatchNorm2d(channels),
    )


@register_fusion("gaff")
class GAFFFusion(FusionBlock):
    """SE recalibration, guided residual injection and a direct or bottleneck merge."""

    def __init__(
        self,
        channels: int,
        *,
        num_heads: int = 1,
        form: str = "reference",
        se_ratio: int = 4,
        guidance: str = "separate",
        merge: str = "direct",
    ) -> None:
        super().__init__()
        del num_heads, form  # same structure in both forms
        if se_ratio not in SE_RATIOS:
            raise ValueError(f"GAFF se_ratio must be one of {SE_RATIOS}, got {se_ratio}")
        if guidance not in GUIDANCE:
            raise ValueError(f"GAFF guidance must be one of {GUIDANCE}, got {guidance!r}")
        if merge not in MERGES:
            raise ValueError(f"GAFF merge must be one of {MERGES}, got {merge!r}")
        self.channels = channels
        self.se_a = SqueezeExcite(channels, se_ratio)
        self.se_b = SqueezeExcite(channels, se_ratio)
        self.guidance = Guidance(channels, shared=guidance == "shared")
        self.merge = _merge(channels, merge)

    def forward(self, x_a: Tensor, x_b: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        check_pair(x_a, x_b, self.channels)
        g_a, g_b = self.guidance(torch.cat([x_a, x_b], dim=1))
        r_a = self.se_a(x_a) + g_a * x_b
        r_b = self.se_b(x_b) + g_b * x_a
        return self.merge(torch.cat([r_a, r_b], dim=1)), r_a, r_b
