"""Accuracy and CPU time of the detector runtime as the payload runs it, per engine setting.

``payload-app detector engines --checkpoint C --data DIR``: every frame of a dataset directory
goes through :class:`~payload_app.detect.runtime.DetectorRuntime` (uint8 frame in, Detections
out, exactly the payload's call) once per variant (engine, threads, proposals). For each: COCO
mAP50 / mAP (:func:`payload_app.detect.evaluate.coco_metrics`, native pixels), the worker's
CPU and wall milliseconds per frame, start-up seconds, and against the first variant the
largest box and score differences of one-to-one matched detections
(:func:`payload_app.detect.export.matched_diffs`) and whether every frame kept its count.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_VARIANTS: tuple[Mapping[str, Any], ...] = (
    {"engine": "torch", "threads": 1},
    {"engine": "onnxruntime", "threads": 1},
)


def check_engines(checkpoint: str | Path, data_dir: str | Path, *,
                  variants: Sequence[Mapping[str, Any]] = DEFAULT_VARIANTS,
                  score_threshold: float = 0.05) -> list[dict[str, Any]]:
    """One row per variant (``DetectorSettings`` fields over a CPU default; see the module doc)."""
    from payload_app.detect.data import DatasetIndex
    from payload_app.detect.data.frames import load_image
    from payload_app.detect.evaluate import FramePrediction, FrameTruth, coco_metrics
    from payload_app.detect.export import matched_diffs
    from payload_app.detect.runtime import DetectorRuntime
    from payload_app.detect.settings import DetectorSettings

    index = DatasetIndex(data_dir)
    records = [index.records[stem] for stem in index.stems]
    if not records:
        raise ValueError(f"{data_dir}: no usable frames")
    images = [load_image(r.image_path) for r in records]
    truths = [FrameTruth(i, r.boxes_xyxy_px, r.labels, r.height_px, r.width_px, r.condition)
              for i, r in enumerate(records)]
    rows: list[dict[str, Any]] = []
    first: list[FramePrediction] | None = None
    for variant in variants:
        settings = DetectorSettings.model_validate(
            {"checkpoint": Path(checkpoint), "device": "cpu", "score_threshold": score_threshold, **variant})
        t0 = time.perf_counter()
        with DetectorRuntime(settings) as runtime:
            start_s = time.perf_counter() - t0
            predictions = []
            for i, image in enumerate(images):
                dets = runtime.detect_sync(image)
                predictions.append(FramePrediction(
                    i, np.array([d.box_xyxy_px for d in dets], np.float32).reshape(-1, 4),
                    np.array([d.score for d in dets], np.float32), np.array([d.class_id for d in dets], np.int64)))
            summary = runtime.run_summary()
        metrics = coco_metrics(truths, predictions)
        row: dict[str, Any] = {
            **variant, "frames": len(images), "detections": metrics.detections,
            "map50": None if metrics.map50 is None else round(100 * metrics.map50, 2),
            "map": None if metrics.map is None else round(100 * metrics.map, 2),
            "cpu_ms_per_frame": summary["cpu_ms"]["median"],  # type: ignore[index]
            "wall_ms_per_frame": summary["wall_ms"]["median"],  # type: ignore[index]
            "start_s": round(start_s, 1),
        }
        if first is None:
            first = predictions
        else:
            diffs = [matched_diffs(a.boxes_xyxy_px, a.scores, b.boxes_xyxy_px, b.scores)
                     for a, b in zip(first, predictions, strict=True)]
            row["vs_first"] = {
                "max_box_diff_px": round(max((d[0] for d in diffs), default=0.0), 4),
                "max_score_diff": round(max((d[1] for d in diffs), default=0.0), 5),
                "same_counts": all(len(a.scores) == len(b.scores) for a, b in zip(first, predictions, strict=True)),
            }
        rows.append(row)
    return rows
