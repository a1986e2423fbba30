"""Parameter counts of detector configurations, beside the paper's Table 1.

Counting builds the model on the ``meta`` device (no memory, no initialization), so even
MiT-B5 takes well under a second. The paper's Table 1 labels: its "B3" (155.40 M) and "B4"
(196.60 M) rows have depths 3,8,27,3 and 3,6,40,3, i.e. MiT-B4 and MiT-B5; MiT-B3 (3,4,18,3)
is not in the table.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from payload_app.detect.mit import count_parameters, mit_spec
from payload_app.detect.model import build_detector

PAPER_TABLE1: dict[str, tuple[str, float]] = {
    "mit_b0": ("MiT-B0", 27.79e6),
    "mit_b1": ("MiT-B1", 60.01e6),
    "mit_b2": ("MiT-B2", 82.10e6),
    "mit_b4": ("MiT-B3 (sic)", 155.40e6),
    "mit_b5": ("MiT-B4 (sic)", 196.60e6),
}
"""Our backbone name -> (the paper's row label, its parameter count)."""

PAPER_BACKBONES: tuple[str, ...] = ("mit_b0", "mit_b1", "mit_b2", "mit_b3", "mit_b4", "mit_b5")


@dataclass(frozen=True)
class ParamBreakdown:
    """Parameter counts of one detector by part (whole numbers of parameters)."""

    backbone: str
    depths: tuple[int, int, int, int]
    encoders: int
    fusion: int
    fpn: int
    rpn: int
    roi_heads: int

    @property
    def total(self) -> int:
        return self.encoders + self.fusion + self.fpn + self.rpn + self.roi_heads

    @property
    def paper_label(self) -> str | None:
        row = PAPER_TABLE1.get(self.backbone)
        return row[0] if row else None

    @property
    def paper_params(self) -> float | None:
        row = PAPER_TABLE1.get(self.backbone)
        return row[1] if row else None

    @property
    def diff_percent(self) -> float | None:
        """Relative difference to the paper's count in percent (None if not in Table 1)."""
        paper = self.paper_params
        return None if paper is None else 100.0 * (self.total - paper) / paper


def parameter_breakdown(**build_kwargs: Any) -> ParamBreakdown:
    """Count the parameters of ``build_detector(**build_kwargs)`` part by part (meta device)."""
    with torch.device("meta"):
        model = build_detector(**build_kwargs)
    body = model.backbone.body
    return ParamBreakdown(
        backbone=model.config.backbone,
        depths=mit_spec(model.config.backbone).depths,
        encoders=count_parameters(body.encoders),
        fusion=count_parameters(body.fusions) + count_parameters(body.te_fusions),
        fpn=count_parameters(model.backbone.fpn),
        rpn=count_parameters(model.rpn),
        roi_heads=count_parameters(model.roi_heads),
    )


def params_table(backbones: tuple[str, ...] = PAPER_BACKBONES, **build_kwargs: Any) -> list[ParamBreakdown]:
    """One :class:`ParamBreakdown` per backbone (defaults: reference MAGE+BiTE at s1-s4, 2 classes)."""
    return [parameter_breakdown(backbone=b, **build_kwargs) for b in backbones]


def format_table(rows: list[ParamBreakdown], *, paper: bool = True) -> str:
    """Plain-text table: our counts by part, total, and (``paper=True``) Table 1 beside it.

    Only the default configuration (reference MAGE+BiTE at s1-s4, dual stream, 2 classes) is
    what Table 1 counts; pass ``paper=False`` for any other.
    """
    header = (
        f"{'backbone':<10} {'depths':<11} {'encoders':>11} {'fusion':>11} {'fpn+heads':>11} {'total':>12}"
        f"  {'paper row':<13} {'paper':>9} {'diff':>7}"
    )
    lines = [header, "-" * len(header)]
    for r in rows:
        label = (r.paper_label if paper else None) or "-"
        paper_m = f"{r.paper_params / 1e6:.2f} M" if paper and r.paper_params else "-"
        diff = f"{r.diff_percent:+.3f}%" if paper and r.diff_percent is not None else "-"
        lines.append(
            f"{r.backbone:<10} {','.join(map(str, r.depths)):<11} {r.encoders:>11,} {r.fusion:>11,}"
            f" {r.fpn + r.rpn + r.roi_heads:>11,} {r.total:>12,}  {label:<13} {paper_m:>9} {diff:>7}"
        )
    return "\n".join(lines)
