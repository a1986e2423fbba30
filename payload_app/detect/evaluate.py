"""COCO box evaluation of a detector on a dataset split (faster-coco-eval), with day/night.

Ground truth and predictions are compared in the native pixels of each frame (xyxy, u right,
v down); predictions made on a resized input are scaled back first, so COCO's small/medium/
large area ranges (< 32², 32²-96², > 96² px) refer to the real image plane. Metrics are
fractions in [0, 1]; a metric COCO cannot define (no ground truth in that area range or
subset) is ``None``.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from faster_coco_eval import COCO, COCOeval_faster
from torch import nn
from torch.utils.data import DataLoader

from payload_app.detect.data import DetectionDataset, FrameRecord, collate_detection
from payload_app.types import Modality

log = logging.getLogger(__name__)

FrameMask = Callable[[FrameRecord], Modality]
"""The modalities a frame's own sensors delivered usable (e.g. :func:`thermal_washout_gate`);
ANDed with the call's ``modality_mask``."""

CATEGORY_NAMES: dict[int, str] = {1: "vehicle"}
METRIC_NAMES: tuple[str, ...] = ("map", "map50", "map75", "map_small", "map_medium", "map_large")


@dataclass(frozen=True)
class FrameTruth:
    """Ground truth of one frame: (N, 4) xyxy px boxes, (N,) labels, image size, day/night."""

    image_id: int
    boxes_xyxy_px: np.ndarray
    labels: np.ndarray
    height_px: int
    width_px: int
    condition: str | None = None


@dataclass(frozen=True)
class FramePrediction:
    """Detections on one frame: (M, 4) xyxy px boxes in native pixels, (M,) scores, labels."""

    image_id: int
    boxes_xyxy_px: np.ndarray
    scores: np.ndarray
    labels: np.ndarray


@dataclass(frozen=True)
class CocoMetrics:
    """COCO bbox AP at IoU .50:.95 (``map``), .50, .75 and per area range; ``None`` = undefined."""

    map: float | None
    map50: float | None
    map75: float | None
    map_small: float | None
    map_medium: float | None
    map_large: float | None
    images: int
    ground_truth_boxes: int
    detections: int


@dataclass(frozen=True)
class EvalResult:
    """Metrics on all frames and per illumination condition (when frames are tagged)."""

    overall: CocoMetrics
    by_condition: Mapping[str, CocoMetrics] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"overall": asdict(self.overall), "by_condition": {k: asdict(v) for k, v in self.by_condition.items()}}

    def to_markdown(self, title: str = "Detection metrics (COCO bbox, %)") -> str:
        rows = [("all", self.overall), *self.by_condition.items()]
        head = "| subset | images | GT boxes | mAP | mAP50 | mAP75 | mAP_S | mAP_M | mAP_L |"
        lines = [f"### {title}", "", head, "|" + "---|" * 9]
        for name, m in rows:
            cells = [format_percent(getattr(m, k)) for k in METRIC_NAMES]
            lines.append(f"| {name} | {m.images} | {m.ground_truth_boxes} | " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"


def format_percent(value: float | None) -> str:
    return "n/a" if value is None else f"{100.0 * value:.2f}"


def _xyxy_to_xywh(boxes: np.ndarray) -> np.ndarray:
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return np.concatenate([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]], axis=1)


def coco_metrics(truths: Sequence[FrameTruth], predictions: Iterable[FramePrediction]) -> CocoMetrics:
    """COCO bbox metrics of ``predictions`` against ``truths`` (only their images count).

    Raises ``ValueError`` if a prediction names an image that has no ground-truth entry.
    """
    images = [{"id": int(t.image_id), "height": int(t.height_px), "width": int(t.width_px)} for t in truths]
    image_ids = {im["id"] for im in images}
    annotations: list[dict[str, Any]] = []
    for t in truths:
        for box, label in zip(_xyxy_to_xywh(t.boxes_xyxy_px), np.asarray(t.labels).reshape(-1), strict=True):
            annotations.append(
                {
                    "id": len(annotations) + 1,
                    "image_id": int(t.image_id),
                    "category_id": int(label),
                    "bbox": [float(v) for v in box],
                    "area": float(box[2] * box[3]),
                    "iscrowd": 0,
                }
            )
    categories = [{"id": k, "name": v} for k, v in CATEGORY_NAMES.items()]
    known = {c["id"] for c in categories}
    categories += [{"id": int(c), "name": f"class_{int(c)}"} for c in {a["category_id"] for a in annotations} - known]
    detections: list[dict[str, Any]] = []
    for p in predictions:
        if int(p.image_id) not in image_ids:
            raise ValueError(f"prediction for image_id {p.image_id}, which has no ground truth entry")
        for box, score, label in zip(
            _xyxy_to_xywh(p.boxes_xyxy_px),
            np.asarray(p.scores).reshape(-1),
            np.asarray(p.labels).reshape(-1),
            strict=True,
        ):
            detections.append(
                {
                    "image_id": int(p.image_id),
                    "category_id": int(label),
                    "bbox": [float(v) for v in box],
                    "score": float(score),
                }
            )
    gt = COCO({"images": images, "annotations": annotations, "categories": categories})
    dt = gt.loadRes(detections)
    evaluator = COCOeval_faster(gt, dt, "bbox", print_function=log.debug)
    evaluator.params.imgIds = sorted(image_ids)
    evaluator.evaluate()
    evaluator.accumulate()
    evaluator.summarize()
    stats: list[float | None] = [None if (v < 0 or not math.isfinite(v)) else float(v) for v in evaluator.stats[:6]]
    if not annotations:
        stats = [None] * 6
    return CocoMetrics(
        map=stats[0],
        map50=stats[1],
        map75=stats[2],
        map_small=stats[3],
        map_medium=stats[4],
        map_large=stats[5],
        images=len(images),
        ground_truth_boxes=len(annotations),
        detections=len(detections),
    )


def evaluate_detections(truths: Sequence[FrameTruth], predictions: Sequence[FramePrediction]) -> EvalResult:
    """Overall metrics plus one entry per condition (``day``/``night``) present in ``truths``."""
    overall = coco_metrics(truths, predictions)
    by_condition: dict[str, CocoMetrics] = {}
    for condition in sorted({t.condition for t in truths if t.condition is not None}):
        subset = [t for t in truths if t.condition == condition]
        ids = {t.image_id for t in subset}
        by_condition[condition] = coco_metrics(subset, [p for p in predictions if p.image_id in ids])
    return EvalResult(overall, by_condition)


@torch.no_grad()
def thermal_washout_gate(min_span_k: float) -> FrameMask:
    """The payload's wash-out gate (``[sensors.agc] washout_span_counts``) on recorded frames: a
    frame whose manifest ``thermal_span_k`` (the LWIR scene span between the AGC percentiles, K)
    is under ``min_span_k`` has no usable thermal; frames without that tag keep every modality."""
    if not (math.isfinite(min_span_k) and min_span_k > 0):
        raise ValueError(f"thermal wash-out gate {min_span_k} K: must be finite and > 0")

    def gate(record: FrameRecord) -> Modality:
        span = record.tags.get("thermal_span_k")
        if isinstance(span, (int, float)) and math.isfinite(span) and span < min_span_k:
            return Modality.ALL & ~Modality.THERMAL
        return Modality.ALL

    return gate


def _masked_groups(masks: Sequence[Modality | None]) -> dict[Modality | None, list[int]]:
    """Batch positions grouped by their mask, in first-seen order."""
    groups: dict[Modality | None, list[int]] = {}
    for i, mask in enumerate(masks):
        groups.setdefault(mask, []).append(i)
    return groups


def predict_dataset(
    model: nn.Module,
    dataset: DetectionDataset,
    *,
    device: torch.device | str = "cpu",
    batch_size: int = 2,
    workers: int = 0,
    modality_mask: Modality | None = None,
    frame_mask: FrameMask | None = None,
) -> tuple[list[FrameTruth], list[FramePrediction]]:
    """Run ``model`` (torchvision detection API, eval mode) on every frame of ``dataset``.

    Ground truth comes from the dataset index (native pixels); predictions are scaled from
    the model input size back to native pixels. Frames that cannot be read are left out.
    ``modality_mask`` (the detector's per-call failed-sensor mask) is passed only when given;
    ``frame_mask`` narrows it per frame (a batch runs once per distinct mask in it).
    """
    device = torch.device(device)
    was_training = model.training
    model.eval()
    loader = DataLoader(
        dataset, batch_size=batch_size, shuffle=False, num_workers=workers, collate_fn=collate_detection
    )
    truths: list[FrameTruth] = []
    predictions: list[FramePrediction] = []
    try:
        for images, targets in loader:
            if not images:
                continue
            batch = [im.to(device) for im in images]
            masks: list[Modality | None] = [modality_mask] * len(batch)
            if frame_mask is not None:
                records = [dataset.index.records[dataset.stems[int(t["image_id"])]] for t in targets]
                masks = [(modality_mask if modality_mask is not None else Modality.ALL) & frame_mask(r)
                         for r in records]
            outputs: list[Any] = [None] * len(batch)
            for mask, where in _masked_groups(masks).items():
                part = [batch[i] for i in where]
                for i, out in zip(where, model(part) if mask is None else model(part, modality_mask=mask),
                                  strict=True):
                    outputs[i] = out
            for image, target, out in zip(images, targets, outputs, strict=True):
                i = int(target["image_id"])
                record = dataset.index.records[dataset.stems[i]]
                sy = record.height_px / image.shape[-2]
                sx = record.width_px / image.shape[-1]
                scale = np.array([sx, sy, sx, sy], dtype=np.float32)
                truths.append(
                    FrameTruth(
                        i, record.boxes_xyxy_px, record.labels, record.height_px, record.width_px, record.condition
                    )
                )
                predictions.append(
                    FramePrediction(
                        i,
                        out["boxes"].detach().float().cpu().numpy() * scale,
                        out["scores"].detach().float().cpu().numpy(),
                        out["labels"].detach().cpu().numpy(),
                    )
                )
    finally:
        model.train(was_training)
    return truths, predictions


def evaluate_model(
    model: nn.Module,
    dataset: DetectionDataset,
    *,
    device: torch.device | str = "cpu",
    batch_size: int = 2,
    workers: int = 0,
    modality_mask: Modality | None = None,
    frame_mask: FrameMask | None = None,
) -> EvalResult:
    """COCO metrics of ``model`` on ``dataset`` (overall and per day/night tag)."""
    truths, predictions = predict_dataset(
        model, dataset, device=device, batch_size=batch_size, workers=workers, modality_mask=modality_mask,
        frame_mask=frame_mask,
    )
    if not truths:
        raise ValueError("evaluation: no readable frame in the split")
    return evaluate_detections(truths, predictions)


def write_eval_report(
    result: EvalResult, out_dir: str | Path, *, stem: str = "eval", extra: Mapping[str, Any] | None = None
) -> tuple[Path, Path]:
    """Write ``<stem>.json`` (metrics + ``extra``) and ``<stem>.md`` (a table) into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out / f"{stem}.json", out / f"{stem}.md"
    json_path.write_text(json.dumps({**(extra or {}), **result.to_dict()}, indent=2) + "\n")
    md_path.write_text(result.to_markdown())
    return json_path, md_path


@dataclass(frozen=True)
class CheckpointEval:
    """Result of :func:`evaluate_checkpoint`: metrics, which split was used, model size."""

    result: EvalResult
    split: str
    frames: int
    parameters: int
    gated_frames: int = 0
    """Frames whose own ``frame_mask`` took a modality away (e.g. a washed-out thermal image)."""


def evaluate_checkpoint(
    checkpoint: str | Path,
    data_dir: str | Path,
    *,
    split: str = "test",
    device: torch.device | str = "cpu",
    batch_size: int = 2,
    input_size_hw: tuple[int, int] | None = None,
    without: Sequence[str] = (),
    frame_mask: FrameMask | None = None,
) -> CheckpointEval:
    """Evaluate a saved detector on one split of ``data_dir``.

    The split is the one the checkpoint was trained with: split files when the dataset has
    them, else the split rule and seed stored in the checkpoint (``train_config``), so a
    computed test split never overlaps the frames it was trained on. ``split="all"`` uses
    every usable frame. An empty test split falls back to ``val`` (logged). The input size
    defaults to the training one. ``without`` names modalities to blank as failed sensors
    (e.g. ``["thermal"]``: robustness to a lost stream). Raises ``ValueError`` for an unknown
    split or modality name. ``frame_mask`` blanks what each frame's own sensors could not deliver
    (:func:`thermal_washout_gate`), as the payload does live.
    """
    return evaluate_checkpoint_without(checkpoint, data_dir, [without], split=split, device=device,
                                       batch_size=batch_size, input_size_hw=input_size_hw,
                                       frame_mask=frame_mask)[0]


def evaluate_checkpoint_without(
    checkpoint: str | Path,
    data_dir: str | Path,
    conditions: Sequence[Sequence[str]],
    *,
    split: str = "test",
    device: torch.device | str = "cpu",
    batch_size: int = 2,
    input_size_hw: tuple[int, int] | None = None,
    frame_mask: FrameMask | None = None,
) -> list[CheckpointEval]:
    """:func:`evaluate_checkpoint` once per entry of ``conditions`` (each the ``without`` of one
    evaluation), loading the checkpoint and indexing the split once."""
    from payload_app.detect.augment import build_transform
    from payload_app.detect.checkpoint import load_checkpoint
    from payload_app.detect.data import SPLIT_NAMES, DatasetIndex, SplitSpec, resolve_splits

    if split not in (*SPLIT_NAMES, "all"):
        raise ValueError(f"split {split!r}; allowed: {', '.join((*SPLIT_NAMES, 'all'))}")
    masks = [Modality.ALL & ~Modality.parse(list(without)) if without else None for without in conditions]
    loaded = load_checkpoint(checkpoint, map_location=device)
    train_cfg = loaded.extra.get("train_config") or {}
    spec_data = dict(train_cfg.get("split") or {})
    if "fractions" in spec_data:
        spec_data["fractions"] = tuple(spec_data["fractions"])
    spec = SplitSpec(**spec_data)
    if input_size_hw is None and train_cfg.get("input_size_hw"):
        input_size_hw = (int(train_cfg["input_size_hw"][0]), int(train_cfg["input_size_hw"][1]))
    index = DatasetIndex(data_dir)
    if split == "all":
        stems = index.stems
    else:
        splits = resolve_splits(index, spec)
        stems = splits[split]
        if not stems and split == "test":
            log.warning("%s: the test split is empty; evaluating on val", data_dir)
            split, stems = "val", splits["val"]
    if not stems:
        raise ValueError(f"{data_dir}: split {split!r} has no usable frames")
    dataset = DetectionDataset(index, stems, build_transform(train=False, input_size_hw=input_size_hw))
    parameters = sum(p.numel() for p in loaded.model.parameters())
    gated = 0 if frame_mask is None else sum(frame_mask(index.records[s]) != Modality.ALL for s in stems)
    return [CheckpointEval(evaluate_model(loaded.model, dataset, device=device, batch_size=batch_size,
                                          modality_mask=mask, frame_mask=frame_mask),
                           split, len(stems), parameters, gated)
            for mask in masks]
