"""MAGE: Modality-Aware Gated Exchange (channel and spatial gates from the joint descriptor).

Gates are computed from ``z = [x_a || x_b]`` (B, 2C, H, W):

* channel gates: ``[GAP(z) || GMP(z)]`` (B, 4C) -> Linear(4C, 4C) -> ReLU -> Linear(4C, 2C)
  -> sigmoid, split into ``w_c[b->a]`` and ``w_c[a->b]`` (B, C, 1, 1);
* spatial gates: 1x1 conv 2C -> C -> ReLU -> 1x1 conv C -> 2 -> sigmoid, split into
  ``w_s[b->a]`` and ``w_s[a->b]`` (B, 1, H, W).

Two ways of applying them (same parameters):

* ``reference`` (the authors' code, CMX's feature-rectify module): additive,
  ``x_a + 0.5 * w_c * x_b + 0.5 * w_s * x_b``;
* ``paper`` (Eq. 1-2): multiplicative, ``x_a + w_s * (w_c * x_b)``.

The ``mage`` fusion operator (MAGE-only ablation) merges the two rectified maps with a direct
1x1 conv + BatchNorm.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from payload_app.detect.fusion.base import FORMS, FusionBlock, check_pair, merge_direct
from payload_app.detect.fusion.registry import register_fusion


class ChannelGates(nn.Module):
    """(B, C, H, W) x2 -> two directional channel gates (B, C, 1, 1) in [0, 1]."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(4 * channels, 4 * channels), nn.ReLU(inplace=True), nn.Linear(4 * channels, 2 * channels)
        )

    def forward(self, z: Tensor) -> tuple[Tensor, Tensor]:
        pooled = torch.cat([z.mean(dim=(2, 3)), z.amax(dim=(2, 3))], dim=1)
        gates = torch.sigmoid(self.mlp(pooled))[:, :, None, None]
        to_b, to_a = gates.chunk(2, dim=1)  # index 1 gates the update of stream a (CMX order)
        return to_a, to_b


class SpatialGates(nn.Module):
    """(B, 2C, H, W) -> two directional spatial gates (B, 1, H, W) in [0, 1]."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.head = nn.Sequential(
            nn.Conv2d(2 * channels, channels, 1), nn.ReLU(inplace=True), nn.Conv2d(channels, 2, 1)
        )

    def forward(self, z: Tensor) -> tuple[Tensor, Tensor]:
        gates = torch.sigmoid(self.head(z))
        to_b, to_a = gates.chunk(2, dim=1)
        return to_a, to_b


class MAGE(nn.Module):
    """Rectify two (B, C, H, W) streams with cross-stream gated residuals; returns both."""

    def __init__(self, channels: int, *, form: str = "reference", mix: float = 0.5) -> None:
        super().__init__()
        if form not in FORMS:
            raise ValueError(f"unknown form {form!r}; allowed: {', '.join(FORMS)}")
        self.channels = channels
        self.form = form
        self.mix = mix
        self.channel_gates = ChannelGates(channels)
        self.spatial_gates = SpatialGates(channels)

    def forward(self, x_a: Tensor, x_b: Tensor) -> tuple[Tensor, Tensor]:
        z = torch.cat([x_a, x_b], dim=1)
        c_a, c_b = self.channel_gates(z)
        s_a, s_b = self.spatial_gates(z)
        if self.form == "reference":
            out_a = x_a + self.mix * c_a * x_b + self.mix * s_a * x_b
            out_b = x_b + self.mix * c_b * x_a + self.mix * s_b * x_a
        else:
            out_a = x_a + s_a * (c_a * x_b)
            out_b = x_b + s_b * (c_b * x_a)
        return out_a, out_b


@register_fusion("mage")
class MAGEFusion(FusionBlock):
    """MAGE-only ablation: MAGE rectification, then a direct 1x1 merge of the concat."""

    def __init__(self, channels: int, *, num_heads: int = 1, form: str = "reference") -> None:
        super().__init__()
        del num_heads  # attention-free
        self.channels = channels
        self.mage = MAGE(channels, form=form)
        self.merge = merge_direct(channels)

    def forward(self, x_a: Tensor, x_b: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        check_pair(x_a, x_b, self.channels)
        r_a, r_b = self.mage(x_a, x_b)
        return self.merge(torch.cat([r_a, r_b], dim=1)), r_a, r_b
