"""Mix-Transformer (MiT, SegFormer) encoders built from timm's ``PyramidVisionTransformerV2``.

timm's PVTv2 with MLP ratio 4 at every stage, SR ratios 8/4/2/1 and heads 1/2/5/8 *is* MiT
(overlapping 7x7/s4 then 3x3/s2 patch embeddings, spatial-reduction attention, Mix-FFN with a
3x3 depthwise conv); MiT-B1 has exactly 13,151,424 parameters with 3 input channels and
13,148,288 with 2. :class:`MiTEncoder` runs it stage by stage so that fusion blocks can sit
between the stages: ``stage(i, x)`` maps an NCHW input to the NCHW map of stage ``i`` at
stride ``4 * 2**i`` (i = 0..3) with :attr:`MiTSpec.dims` ``[i]`` channels.
"""

from __future__ import annotations

from dataclasses import dataclass

from timm.models.pvt_v2 import PyramidVisionTransformerV2
from torch import Tensor, nn

STAGE_STRIDES: tuple[int, int, int, int] = (4, 8, 16, 32)


@dataclass(frozen=True)
class MiTSpec:
    """Widths, depths and attention layout of one MiT variant (four stages)."""

    dims: tuple[int, int, int, int]
    depths: tuple[int, int, int, int]
    heads: tuple[int, int, int, int] = (1, 2, 5, 8)
    sr_ratios: tuple[int, int, int, int] = (8, 4, 2, 1)
    mlp_ratio: float = 4.0


MIT_SPECS: dict[str, MiTSpec] = {
    "mit_b0": MiTSpec(dims=(32, 64, 160, 256), depths=(2, 2, 2, 2)),
    "mit_b1": MiTSpec(dims=(64, 128, 320, 512), depths=(2, 2, 2, 2)),
    "mit_b2": MiTSpec(dims=(64, 128, 320, 512), depths=(3, 4, 6, 3)),
    "mit_b3": MiTSpec(dims=(64, 128, 320, 512), depths=(3, 4, 18, 3)),
    "mit_b4": MiTSpec(dims=(64, 128, 320, 512), depths=(3, 8, 27, 3)),
    "mit_b5": MiTSpec(dims=(64, 128, 320, 512), depths=(3, 6, 40, 3)),
    # Small variants for CPU training (not in the paper).
    "mit_tiny": MiTSpec(dims=(16, 32, 64, 128), depths=(1, 1, 1, 1), heads=(1, 1, 2, 4)),
    "mit_small": MiTSpec(dims=(32, 64, 128, 256), depths=(1, 1, 2, 1), heads=(1, 2, 4, 8)),
}


def mit_spec(name: str) -> MiTSpec:
    """The :class:`MiTSpec` named ``name``; ``ValueError`` naming the allowed names otherwise."""
    try:
        return MIT_SPECS[name]
    except KeyError:
        raise ValueError(f"unknown backbone {name!r}; allowed: {', '.join(MIT_SPECS)}") from None


class MiTEncoder(nn.Module):
    """One MiT stream, run stage by stage.

    Args:
        spec: the variant (see :data:`MIT_SPECS`).
        in_chans: input channels of this stream (3 for RGB, 2 for thermal+event, 1 for one).
        drop_path_rate: stochastic depth, linearly increasing over all blocks (MiT default 0.1).
    """

    def __init__(self, spec: MiTSpec, *, in_chans: int, drop_path_rate: float = 0.1) -> None:
        super().__init__()
        if in_chans < 1:
            raise ValueError(f"in_chans must be >= 1, got {in_chans}")
        self.spec = spec
        self.in_chans = in_chans
        pvt = PyramidVisionTransformerV2(
            in_chans=in_chans,
            num_classes=0,
            depths=spec.depths,
            embed_dims=spec.dims,
            num_heads=spec.heads,
            sr_ratios=spec.sr_ratios,
            mlp_ratios=(spec.mlp_ratio,) * 4,
            qkv_bias=True,
            drop_path_rate=drop_path_rate,
        )
        # Keep only what the encoder needs (the classifier head is Identity with num_classes=0).
        self.patch_embed = pvt.patch_embed
        self.stages = pvt.stages

    @property
    def out_channels(self) -> tuple[int, int, int, int]:
        return self.spec.dims

    def stage(self, index: int, x: Tensor) -> Tensor:
        """Run stage ``index`` (0..3): NCHW input (image for 0) -> NCHW map at its stride."""
        if index == 0:
            x = self.patch_embed(x)  # NCHW image -> NHWC tokens at stride 4
        out: Tensor = self.stages[index](x)
        return out

    def forward(self, x: Tensor) -> list[Tensor]:
        """NCHW image (B, in_chans, H, W) -> four NCHW maps at strides 4/8/16/32."""
        feats: list[Tensor] = []
        for i in range(4):
            x = self.stage(i, x)
            feats.append(x)
        return feats


def build_mit(name: str, *, in_chans: int = 3, drop_path_rate: float = 0.1) -> MiTEncoder:
    """MiT encoder ``mit_b0`` .. ``mit_b5`` (or a small CPU variant) with ``in_chans`` inputs."""
    return MiTEncoder(mit_spec(name), in_chans=in_chans, drop_path_rate=drop_path_rate)


def count_parameters(module: nn.Module) -> int:
    """Number of parameters (works on the meta device too)."""
    return sum(p.numel() for p in module.parameters())


__all__ = ["MIT_SPECS", "STAGE_STRIDES", "MiTEncoder", "MiTSpec", "build_mit", "count_parameters", "mit_spec"]
