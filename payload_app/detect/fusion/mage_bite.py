"""MAGE+BiTE, the paper's baseline fusion block: MAGE rectifies both streams, BiTE merges them.

Returns ``(BiTE(MAGE(a, b)), MAGE_a, MAGE_b)``: the fused map for the FPN and the rectified
streams for the next stage (used by the ``reference`` form).
"""

from __future__ import annotations

from torch import Tensor

from payload_app.detect.fusion.base import FusionBlock, check_pair
from payload_app.detect.fusion.bite import build_bite
from payload_app.detect.fusion.mage import MAGE
from payload_app.detect.fusion.registry import register_fusion


@register_fusion("mage_bite")
class MAGEBiTEFusion(FusionBlock):
    """MAGE then BiTE on two (B, C, H, W) maps; ``form`` selects both sub-structures."""

    def __init__(self, channels: int, *, num_heads: int = 1, form: str = "reference") -> None:
        super().__init__()
        self.channels = channels
        self.mage = MAGE(channels, form=form)
        self.bite = build_bite(channels, num_heads=num_heads, form=form)

    def forward(self, x_a: Tensor, x_b: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        check_pair(x_a, x_b, self.channels)
        r_a, r_b = self.mage(x_a, x_b)
        return self.bite(r_a, r_b), r_a, r_b
