"""CSSA: Channel Switching and Spatial Attention (lightweight fusion ablation).

1. Per stream, ECA channel scores ``s = sigmoid(Conv1d_k(GAP(x)))`` (B, C) with the ECA
   kernel size ``k`` derived from C.
2. Channel switching: channels scoring below ``tau`` are replaced by the same-index channels
   of the other stream. The hard keep mask ``1[s >= tau]`` is made learnable with a
   *straight-through estimator*: the forward pass uses the hard mask, the backward pass takes
   the gradient of the soft score ``s`` (the authors' code has no gradient path here, so its
   switching followed a random frozen kernel).
3. Spatial selection: a small conv head (channel-wise mean and max of both switched maps,
   4 maps -> 7x7 conv -> sigmoid) predicts a per-pixel gate ``g`` (B, 1, H, W), and
   ``fused = g * a' + (1 - g) * b'``.

The switched maps are the "rectified" streams passed to the next stage.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from payload_app.detect.fusion.base import FusionBlock, check_pair
from payload_app.detect.fusion.registry import register_fusion


def eca_kernel_size(channels: int, gamma: float = 2.0, beta: float = 1.0) -> int:
    """ECA's adaptive odd kernel size ``|log2(C)/gamma + beta/gamma|``."""
    k = int(abs(math.log2(channels) / gamma + beta / gamma))
    return k if k % 2 else k + 1


class ECAScores(nn.Module):
    """(B, C, H, W) -> channel scores (B, C) in [0, 1]: GAP -> Conv1d -> sigmoid."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        k = eca_kernel_size(channels)
        self.conv = nn.Conv1d(1, 1, k, padding=k // 2, bias=False)

    def forward(self, x: Tensor) -> Tensor:
        return torch.sigmoid(self.conv(x.mean(dim=(2, 3))[:, None, :]))[:, 0, :]


def _mean_max(x: Tensor) -> Tensor:
    """(B, C, H, W) -> (B, 2, H, W): channel-wise mean and max."""
    return torch.cat([x.mean(1, keepdim=True), x.amax(1, keepdim=True)], dim=1)


def straight_through_keep(scores: Tensor, tau: float) -> Tensor:
    """Hard mask ``scores >= tau`` (forward) with the identity gradient of ``scores`` (backward)."""
    hard = (scores >= tau).to(scores.dtype)
    return hard + (scores - scores.detach())  # exactly the hard mask in the forward pass


@register_fusion("cssa")
class CSSAFusion(FusionBlock):
    """Channel switching with threshold ``tau`` (0 < tau < 1), then per-pixel stream selection."""

    def __init__(self, channels: int, *, num_heads: int = 1, form: str = "reference", tau: float = 0.5) -> None:
        super().__init__()
        del num_heads, form  # same structure in both forms
        if not 0.0 < tau < 1.0:
            raise ValueError(f"CSSA threshold tau must be in (0, 1), got {tau}")
        self.channels = channels
        self.tau = tau
        self.scores_a = ECAScores(channels)
        self.scores_b = ECAScores(channels)
        self.spatial = nn.Conv2d(4, 1, 7, padding=3)

    def forward(self, x_a: Tensor, x_b: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        check_pair(x_a, x_b, self.channels)
        keep_a = straight_through_keep(self.scores_a(x_a), self.tau)[:, :, None, None]
        keep_b = straight_through_keep(self.scores_b(x_b), self.tau)[:, :, None, None]
        sw_a = keep_a * x_a + (1.0 - keep_a) * x_b
        sw_b = keep_b * x_b + (1.0 - keep_b) * x_a
        desc = torch.cat([_mean_max(sw_a), _mean_max(sw_b)], dim=1)
        gate = torch.sigmoid(self.spatial(desc))
        return gate * sw_a + (1.0 - gate) * sw_b, sw_a, sw_b
