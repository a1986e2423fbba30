"""The contract every fusion operator meets.

A fusion block takes two aligned NCHW maps of one backbone stage, ``x_a`` (RGB stream) and
``x_b`` (thermal+event stream), both (B, C, H, W), and returns three (B, C, H, W) maps:
``(fused, next_a, next_b)``. ``fused`` feeds the FPN; ``next_a``/``next_b`` are the
*rectified* streams that the next stage consumes in the ``reference`` form (in the ``paper``
form the next stage takes ``fused`` instead). Stride and width are always preserved.
"""

from __future__ import annotations

from torch import Tensor, nn

FORMS: tuple[str, ...] = ("reference", "paper")
"""``reference``: the authors' published code structure; ``paper``: the equations as written."""


class FusionBlock(nn.Module):
    """Base class of fusion operators (see the module docstring for the contract)."""

    channels: int

    def forward(self, x_a: Tensor, x_b: Tensor) -> tuple[Tensor, Tensor, Tensor]:  # pragma: no cover
        raise NotImplementedError


def check_pair(x_a: Tensor, x_b: Tensor, channels: int) -> None:
    """Raise ``ValueError`` unless both maps are (B, channels, H, W) with the same shape."""
    if x_a.dim() != 4 or x_a.shape != x_b.shape or x_a.shape[1] != channels:
        raise ValueError(
            f"fusion expects two (B, {channels}, H, W) maps of equal shape, got "
            f"{tuple(x_a.shape)} and {tuple(x_b.shape)}"
        )


def merge_direct(channels: int) -> nn.Sequential:
    """Direct merge of a (B, 2C, H, W) concat to (B, C, H, W): 1x1 conv + BatchNorm."""
    return nn.Sequential(nn.Conv2d(2 * channels, channels, 1, bias=False), nn.BatchNorm2d(channels))
