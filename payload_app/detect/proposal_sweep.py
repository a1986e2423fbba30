"""Accuracy and speed of a trained detector at several RPN proposal budgets.

The runtime's reduced proposal count is only a good default if it costs no accuracy on the
operator's own model and data; this measures it: for each ``(pre_nms, post_nms)`` budget the
checkpoint's model is evaluated (COCO mAP / mAP50 via :mod:`payload_app.detect.evaluate`) on
every frame of a dataset directory and timed per frame.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from payload_app.detect.checkpoint import load_checkpoint

DEFAULT_BUDGETS: tuple[tuple[int, int], ...] = ((1000, 1000), (1000, 300), (500, 100), (300, 50))


@dataclass(frozen=True)
class SweepRow:
    """One proposal budget: COCO metrics (fractions, None if undefined) and seconds per frame."""

    pre_nms: int
    post_nms: int
    map: float | None
    map50: float | None
    frames: int
    s_per_frame: float


def parse_budget(text: str) -> tuple[int, int]:
    """``"500/100"`` -> ``(500, 100)``; ``ValueError`` naming the bad text otherwise."""
    try:
        pre, post = (int(v) for v in text.split("/"))
    except ValueError:
        raise ValueError(f"proposal budget {text!r} must look like PRE/POST, e.g. 500/100") from None
    if pre < 1 or post < 1:
        raise ValueError(f"proposal budget {text!r}: both counts must be >= 1")
    return pre, post


def sweep_proposals(
    checkpoint: str | Path,
    data_dir: str | Path,
    *,
    budgets: Sequence[tuple[int, int]] = DEFAULT_BUDGETS,
    input_size_hw: tuple[int, int] | None = None,
    batch_size: int = 1,
) -> list[SweepRow]:
    """Evaluate ``checkpoint`` on all frames of ``data_dir`` once per proposal budget.

    ``input_size_hw`` defaults to the training input size stored in the checkpoint (native
    resolution when none is stored). Use a directory the model was not trained on.
    """
    from payload_app.detect.augment import build_transform
    from payload_app.detect.data import DatasetIndex, DetectionDataset
    from payload_app.detect.evaluate import evaluate_model

    loaded = load_checkpoint(checkpoint)
    if input_size_hw is None:
        stored = (loaded.extra.get("train_config") or {}).get("input_size_hw")
        input_size_hw = (int(stored[0]), int(stored[1])) if stored else None
    index = DatasetIndex(data_dir)
    if not index.stems:
        raise ValueError(f"{data_dir}: no usable frames")
    dataset = DetectionDataset(index, index.stems, build_transform(train=False, input_size_hw=input_size_hw))
    rows = []
    for pre, post in budgets:
        loaded.model.set_proposals(pre_nms_top_n=pre, post_nms_top_n=post)
        t0 = time.perf_counter()
        with torch.inference_mode():
            result = evaluate_model(loaded.model, dataset, batch_size=batch_size)
        elapsed = time.perf_counter() - t0
        m = result.overall
        rows.append(SweepRow(pre, post, m.map, m.map50, m.images, elapsed / max(1, m.images)))
    return rows


def format_sweep(rows: Sequence[SweepRow]) -> str:
    """Plain-text table of a sweep (mAP in percent)."""

    def pct(v: float | None) -> str:
        return "n/a" if v is None else f"{100 * v:.2f}"

    lines = [f"{'pre/post NMS':>13} {'mAP':>7} {'mAP50':>7} {'frames':>7} {'s/frame':>8}"]
    for r in rows:
        budget = f"{r.pre_nms}/{r.post_nms}"
        lines.append(f"{budget:>13} {pct(r.map):>7} {pct(r.map50):>7} {r.frames:>7} {r.s_per_frame:>8.3f}")
    return "\n".join(lines)
