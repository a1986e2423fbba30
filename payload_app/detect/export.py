"""Export a detector to TorchScript or ONNX, with a numeric parity check against eager mode.

What works (and what we chose): the *whole* Faster R-CNN, transform and post-processing
included, wrapped by :class:`ExportWrapper` as ``(image (5, H, W) float in [0, 1],
channel_keep (5,) float 0/1) -> (boxes (N, 4) xyxy px, labels (N,) int64, scores (N,))``:

* TorchScript by ``torch.jit.trace`` (``torch.jit.script`` cannot compile timm's encoder and
  the custom transform); torchvision's detection ops are trace-friendly, so the graph stays
  correct for other images and detection counts;
* ONNX by the TorchScript-based exporter (``dynamo=False``, opset 17), the path torchvision
  supports for Faster R-CNN; it runs with onnxruntime on CPU.

Both bake in the input size (the common plane, 301 x 391 by default): the exported file is
for that size only. ``channel_keep`` masks failed sensors at run time (0 = absent).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor, nn

from payload_app.detect.checkpoint import load_checkpoint
from payload_app.detect.model import TriModalFasterRCNN
from payload_app.types import FRAME_HEIGHT_PX, FRAME_WIDTH_PX

FORMATS: tuple[str, ...] = ("torchscript", "onnx")
ONNX_OPSET = 17
BOX_ATOL_PX = 0.1
SCORE_ATOL = 1e-3
INPUT_NAMES = ["image", "channel_keep"]
OUTPUT_NAMES = ["boxes", "labels", "scores"]


class ExportError(RuntimeError):
    """Export failed or the exported file cannot be run; the message says which step."""


class ExportWrapper(nn.Module):
    """Single-image, tensor-only interface of a detector (eval mode) for tracing/export."""

    def __init__(self, model: TriModalFasterRCNN) -> None:
        super().__init__()
        self.model = model.eval()

    def forward(self, image: Tensor, channel_keep: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        mean: Tensor = self.model.transform.channel_mean
        masked = torch.where(channel_keep[:, None, None] > 0.5, image, mean[:, None, None].expand_as(image))
        det = self.model([masked])[0]
        return det["boxes"], det["labels"], det["scores"]


@dataclass(frozen=True)
class ParityReport:
    """Eager vs exported outputs on the same inputs (max abs differences over all images).

    ``ok``: same detection counts, boxes within :data:`BOX_ATOL_PX`, scores within :data:`SCORE_ATOL`.
    """

    images: int
    detections_eager: int
    detections_exported: int
    max_abs_box_diff_px: float
    max_abs_score_diff: float
    eager_s_per_image: float
    exported_s_per_image: float

    @property
    def ok(self) -> bool:
        same = self.detections_eager == self.detections_exported
        return same and self.max_abs_box_diff_px <= BOX_ATOL_PX and self.max_abs_score_diff <= SCORE_ATOL


@dataclass(frozen=True)
class ExportReport:
    """Result of :func:`export_checkpoint`."""

    format: str
    out: Path
    height: int
    width: int
    parity: ParityReport

    @property
    def parity_ok(self) -> bool:
        return self.parity.ok


def _example(height: int, width: int) -> tuple[Tensor, Tensor]:
    gen = torch.Generator().manual_seed(0)
    return torch.rand(5, height, width, generator=gen), torch.ones(5)


def export_model(
    model: TriModalFasterRCNN, fmt: str, out: str | Path, *, height: int = FRAME_HEIGHT_PX, width: int = FRAME_WIDTH_PX
) -> Path:
    """Write ``model`` (moved to CPU, float32, eval) as TorchScript or ONNX to ``out``."""
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format {fmt!r}; allowed: {', '.join(FORMATS)}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    wrapper = ExportWrapper(model.float().cpu().eval())
    example = _example(height, width)
    try:
        with warnings.catch_warnings(), torch.inference_mode(False), torch.no_grad():
            warnings.simplefilter("ignore")  # tracer warnings about python-side shape logic
            if fmt == "torchscript":
                traced = torch.jit.trace(wrapper, example, check_trace=False)
                torch.jit.save(traced, str(out))
            else:
                torch.onnx.export(
                    wrapper,
                    example,
                    str(out),
                    opset_version=ONNX_OPSET,
                    dynamo=False,
                    input_names=INPUT_NAMES,
                    output_names=OUTPUT_NAMES,
                )
    except Exception as exc:
        raise ExportError(f"{fmt} export failed: {type(exc).__name__}: {exc}") from None
    return out


Runner = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def load_exported(path: str | Path, *, threads: int | None = None) -> Runner:
    """A function ``(image (5, H, W) float32, channel_keep (5,) float32) -> (boxes, labels, scores)``.

    ``.onnx`` files run with onnxruntime (CPU, ``threads`` intra-op threads when given);
    anything else is loaded as TorchScript.
    """
    path = Path(path)
    if not path.is_file():
        raise ExportError(f"{path}: exported model not found")
    if path.suffix == ".onnx":
        import onnxruntime as ort

        options = ort.SessionOptions()
        if threads is not None:
            options.intra_op_num_threads = threads
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])

        def run_onnx(image: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            boxes, labels, scores = session.run(OUTPUT_NAMES, {"image": image, "channel_keep": keep})
            return boxes, labels, scores

        return run_onnx
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # torch.jit is deprecated, still supported
        scripted = torch.jit.load(str(path), map_location="cpu")

    def run_ts(image: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with torch.inference_mode():
            boxes, labels, scores = scripted(torch.from_numpy(image), torch.from_numpy(keep))
        return boxes.numpy(), labels.numpy(), scores.numpy()

    return run_ts


def matched_diffs(
    boxes: np.ndarray, scores: np.ndarray, other_boxes: np.ndarray, other_scores: np.ndarray
) -> tuple[float, float]:
    """Max abs box and score differences after pairing the two detection sets one to one.

    Detections with (nearly) tied scores may come out in a different order from the two
    engines, so pairs are matched by the smallest box-plus-score distance
    (:func:`scipy.optimize.linear_sum_assignment`) rather than by index.
    """
    if not len(boxes) or not len(other_boxes):
        return 0.0, 0.0
    box_cost = np.abs(boxes[:, None, :] - other_boxes[None, :, :]).max(axis=2)
    score_cost = np.abs(scores[:, None] - other_scores[None, :])
    rows, cols = linear_sum_assignment(box_cost + 1e3 * score_cost)
    return float(box_cost[rows, cols].max()), float(score_cost[rows, cols].max())


def check_parity(model: TriModalFasterRCNN, exported: str | Path, images: Sequence[Tensor]) -> ParityReport:
    """Run eager ``model`` and the exported file on ``images`` ((5, H, W) floats) and compare.

    Both run once untimed first; the reported seconds per image are the mean of the rest.
    """
    run = load_exported(exported)
    wrapper = ExportWrapper(model.float().cpu().eval())
    keep = torch.ones(5)
    n_eager = n_exp = 0
    box_diff = score_diff = 0.0
    t_eager = t_exp = 0.0
    if images:  # warm-up (first-call allocations), untimed
        with torch.inference_mode():
            wrapper(images[0], keep)
        run(images[0].numpy().astype(np.float32), keep.numpy())
    for image in images:
        t0 = time.perf_counter()
        with torch.inference_mode():
            boxes, _, scores = wrapper(image, keep)
        t1 = time.perf_counter()
        e_boxes, _, e_scores = run(image.numpy().astype(np.float32), keep.numpy())
        t2 = time.perf_counter()
        t_eager, t_exp = t_eager + t1 - t0, t_exp + t2 - t1
        n_eager, n_exp = n_eager + len(boxes), n_exp + len(e_boxes)
        b, s = matched_diffs(boxes.numpy(), scores.numpy(), e_boxes, e_scores)
        box_diff, score_diff = max(box_diff, b), max(score_diff, s)
    count = max(1, len(images))
    return ParityReport(len(images), n_eager, n_exp, box_diff, score_diff, t_eager / count, t_exp / count)


def export_checkpoint(
    checkpoint: str | Path,
    fmt: str,
    out: str | Path,
    *,
    height: int = FRAME_HEIGHT_PX,
    width: int = FRAME_WIDTH_PX,
    parity_images: int = 2,
) -> ExportReport:
    """Load ``checkpoint``, export it, and check parity on ``parity_images`` random frames."""
    loaded = load_checkpoint(checkpoint)
    path = export_model(loaded.model, fmt, out, height=height, width=width)
    gen = torch.Generator().manual_seed(1)
    images = [torch.rand(5, height, width, generator=gen) for _ in range(parity_images)]
    return ExportReport(fmt, path, height, width, check_parity(loaded.model, path, images))


def describe(report: ExportReport) -> dict[str, Any]:
    """JSON-friendly summary of an export."""
    return {"format": report.format, "out": str(report.out), "parity_ok": report.parity_ok, **vars(report.parity)}
