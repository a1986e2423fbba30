"""Multi-stream MiT backbone with fusion hooks at stages s1..s4.

Input: one normalized (B, 5, H, W) batch, channels RGB 0-2, thermal 3, event 4 (H and W
multiples of 32). Streams:

* ``dual`` (default, the paper's): RGB (3 ch) and thermal+event (2 ch) encoders, identical
  architecture, independent weights;
* ``triple``: RGB, thermal and event encoders (1 ch each for T and E); at a fused stage the
  thermal and event maps are fused first, then RGB with that result (two fusion blocks);
* ``single``, ``single_thermal``, ``single_event``: one encoder on RGB, thermal or event alone
  (single-modality models: the other streams are dropped, there is nothing to fuse).

Output: ``OrderedDict`` ``'0'..'3'`` of NCHW maps at strides 4/8/16/32 with the encoder's
widths (what torchvision's FPN expects). Placement follows ``form``:

* ``reference`` (the authors' code): a fused stage sends the fused map to the FPN and the
  *rectified* streams to the next stage;
* ``paper`` (Sec. 3.4): a fused stage *replaces* both streams with the fused map.

In both forms an unfused stage forwards every stream unchanged and taps the FPN with the mean
of the stream maps (parameter-free, width preserved).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

from torch import Tensor, nn

from payload_app.detect.fusion import FORMS, build_fusion
from payload_app.detect.mit import MiTEncoder, mit_spec

STREAM_LAYOUTS: dict[str, tuple[tuple[int, ...], ...]] = {
    "dual": ((0, 1, 2), (3, 4)),
    "triple": ((0, 1, 2), (3,), (4,)),
    "single": ((0, 1, 2),),
    "single_thermal": ((3,),),
    "single_event": ((4,),),
}
"""Input channels of each stream, by layout name."""


def check_stages(stages: Sequence[int]) -> tuple[int, ...]:
    """Validate a fusion-stage subset of {1, 2, 3, 4}; returns it sorted and de-duplicated."""
    bad = [s for s in stages if s not in (1, 2, 3, 4)]
    if bad:
        raise ValueError(f"fusion stages must be a subset of (1, 2, 3, 4), got {tuple(stages)}")
    return tuple(sorted(set(stages)))


class MultiStreamBackbone(nn.Module):
    """Parallel MiT streams with fusion blocks at the chosen stages (1-based ``stages``)."""

    def __init__(
        self,
        *,
        backbone: str = "mit_b1",
        fusion: str = "mage_bite",
        stages: Sequence[int] = (1, 2, 3, 4),
        form: str = "reference",
        layout: str = "dual",
        drop_path_rate: float = 0.1,
        fusion_options: dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        if layout not in STREAM_LAYOUTS:
            raise ValueError(f"unknown stream layout {layout!r}; allowed: {', '.join(STREAM_LAYOUTS)}")
        if form not in FORMS:
            raise ValueError(f"unknown form {form!r}; allowed: {', '.join(FORMS)}")
        spec = mit_spec(backbone)
        self.form = form
        self.layout = layout
        self.channel_groups = STREAM_LAYOUTS[layout]
        self.stages = check_stages(stages) if len(self.channel_groups) > 1 else ()
        self.out_channels_list: list[int] = list(spec.dims)
        self.encoders = nn.ModuleList(
            MiTEncoder(spec, in_chans=len(group), drop_path_rate=drop_path_rate) for group in self.channel_groups
        )
        options = fusion_options or {}
        # fusions[str(stage)] fuses (RGB, other); te_fusions fuses (thermal, event) for "triple".
        self.fusions = nn.ModuleDict(
            {
                str(s): build_fusion(fusion, spec.dims[s - 1], num_heads=spec.heads[s - 1], form=form, **options)
                for s in self.stages
            }
        )
        self.te_fusions = nn.ModuleDict(
            {
                str(s): build_fusion(fusion, spec.dims[s - 1], num_heads=spec.heads[s - 1], form=form, **options)
                for s in (self.stages if layout == "triple" else ())
            }
        )

    def encoder(self, index: int) -> MiTEncoder:
        """The MiT encoder of stream ``index`` (0 = RGB)."""
        encoder = self.encoders[index]
        assert isinstance(encoder, MiTEncoder)
        return encoder

    def _fuse(self, stage: int, maps: list[Tensor]) -> tuple[Tensor, list[Tensor]]:
        """Fuse one stage's stream maps -> (FPN map, streams for the next stage)."""
        key = str(stage)
        if len(maps) == 3:
            te, next_t, next_e = self.te_fusions[key](maps[1], maps[2])
            fused, next_rgb, _ = self.fusions[key](maps[0], te)
            rectified = [next_rgb, next_t, next_e]
        else:
            fused, next_rgb, next_te = self.fusions[key](maps[0], maps[1])
            rectified = [next_rgb, next_te]
        if self.form == "paper":
            return fused, [fused] * len(maps)
        return fused, rectified

    def forward(self, x: Tensor) -> OrderedDict[str, Tensor]:
        """(B, 5, H, W) normalized batch -> ``{'0'..'3'}`` NCHW maps at strides 4/8/16/32."""
        if x.dim() != 4 or x.shape[1] != 5:
            raise ValueError(f"backbone expects a (B, 5, H, W) batch, got {tuple(x.shape)}")
        streams = [x[:, list(group)] for group in self.channel_groups]
        out: OrderedDict[str, Tensor] = OrderedDict()
        for i in range(4):
            maps = [self.encoder(k).stage(i, s) for k, s in enumerate(streams)]
            if i + 1 in self.stages:
                tap, streams = self._fuse(i + 1, maps)
            else:
                tap = maps[0] if len(maps) == 1 else sum(maps[1:], maps[0]) / len(maps)
                streams = maps
            out[str(i)] = tap
        return out
