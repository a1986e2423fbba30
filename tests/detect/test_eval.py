"""The COCO evaluator agrees with hand-checked cases."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from payload_app.detect.evaluate import (
    FramePrediction,
    FrameTruth,
    coco_metrics,
    evaluate_detections,
    write_eval_report,
)

BOX = np.array([[10.0, 10.0, 50.0, 50.0]])  # 40 x 40 px: "medium" (32² < area < 96²)


def _truth(i: int = 0, boxes: np.ndarray = BOX, condition: str | None = None) -> FrameTruth:
    return FrameTruth(i, boxes, np.ones(len(boxes), dtype=np.int64), 100, 100, condition)


def _pred(i: int, boxes: np.ndarray, scores: list[float]) -> FramePrediction:
    return FramePrediction(i, np.asarray(boxes, dtype=float), np.asarray(scores), np.ones(len(scores), dtype=np.int64))


def test_one_perfect_box_is_ap_one() -> None:
    m = coco_metrics([_truth()], [_pred(0, BOX, [0.9])])
    assert m.map == pytest.approx(1.0) and m.map50 == pytest.approx(1.0) and m.map75 == pytest.approx(1.0)
    assert m.map_medium == pytest.approx(1.0)
    assert m.map_small is None and m.map_large is None  # no ground truth in those ranges


def test_box_at_iou_0_6_counts_at_50_not_at_75() -> None:
    # Same height, shifted right: IoU = overlap / union = 40*w_o / (2*1600 - 40*w_o) = 0.6 -> w_o = 30.
    shifted = np.array([[20.0, 10.0, 60.0, 50.0]])
    m = coco_metrics([_truth()], [_pred(0, shifted, [0.9])])
    assert m.map50 == pytest.approx(1.0)
    assert m.map75 == pytest.approx(0.0)


def test_map_averages_ten_iou_thresholds() -> None:
    # Shift 6 px: IoU = 34*40 / (3200 - 34*40) = 0.739, a match at 0.50, 0.55, ..., 0.70: mAP = 5/10.
    m = coco_metrics([_truth()], [_pred(0, np.array([[16.0, 10.0, 56.0, 50.0]]), [0.9])])
    assert m.map == pytest.approx(0.5)


def test_false_positive_ranked_above_true_positive_halves_precision() -> None:
    truths = [_truth(0), _truth(1)]
    preds = [_pred(0, BOX, [0.9]), _pred(1, np.array([[70.0, 70.0, 90.0, 90.0], BOX[0]]), [0.95, 0.5])]
    m = coco_metrics(truths, preds)
    # Ranked: FP (0.95), TP (0.9), TP (0.5): precision envelope = 2/3 over all recall -> AP ~ 0.67
    assert m.map50 == pytest.approx(2 / 3, abs=0.01)


def test_no_detections_and_no_truth() -> None:
    assert coco_metrics([_truth()], []).map == 0.0
    empty = coco_metrics([_truth(boxes=np.zeros((0, 4)))], [_pred(0, BOX, [0.9])])
    assert empty.map is None and empty.detections == 1
    with pytest.raises(ValueError, match="image_id 7"):
        coco_metrics([_truth()], [_pred(7, BOX, [0.9])])


def test_day_night_breakdown_and_reports(tmp_path: Path) -> None:
    truths = [_truth(0, condition="day"), _truth(1, condition="night")]
    preds = [_pred(0, BOX, [0.9]), _pred(1, np.array([[20.0, 10.0, 60.0, 50.0]]), [0.9])]
    result = evaluate_detections(truths, preds)
    assert result.by_condition["day"].map == pytest.approx(1.0)
    assert result.by_condition["night"].map75 == pytest.approx(0.0)
    assert result.overall.images == 2
    json_path, md_path = write_eval_report(result, tmp_path, extra={"checkpoint": "x.pt"})
    doc = json.loads(json_path.read_text())
    assert doc["checkpoint"] == "x.pt" and doc["by_condition"]["night"]["map50"] == pytest.approx(1.0)
    table = md_path.read_text()
    assert "| day | 1 | 1 | 100.00 |" in table and "| night |" in table


def test_predictions_on_a_dataset_scale_back_and_honour_the_modality_mask(tmp_path: Path) -> None:
    import torch

    from payload_app.detect.augment import build_transform
    from payload_app.detect.data import DatasetIndex, DetectionDataset
    from payload_app.detect.evaluate import predict_dataset
    from payload_app.detect.model import build_from_config
    from payload_app.types import Modality
    from tests.detect.test_data_toy import make_toy_dataset
    from tests.detect.tiny import tiny_cpu_config

    index = DatasetIndex(make_toy_dataset(tmp_path / "ds", n_frames=2))
    dataset = DetectionDataset(index, index.stems, build_transform(train=False, input_size_hw=(32, 40)))
    torch.manual_seed(0)
    model = build_from_config(tiny_cpu_config(min_score=0.0))
    truths, full = predict_dataset(model, dataset)
    assert [t.width_px for t in truths] == [80, 80] and truths[0].condition == "day"
    assert max(float(p.boxes_xyxy_px[:, 2].max()) for p in full) > 40  # scaled from 40 px input to 80 px
    _, blind = predict_dataset(model, dataset, modality_mask=Modality.RGB | Modality.EVENT)
    assert not np.allclose(full[0].scores[:5], blind[0].scores[:5])
