"""Evaluation with each frame's own unusable sensor blanked (the payload's thermal wash-out gate
applied to recorded frames): a real tiny model, real files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from payload_app.cli import main
from payload_app.detect.augment import build_transform
from payload_app.detect.data import DatasetIndex, DetectionDataset
from payload_app.detect.evaluate import predict_dataset, thermal_washout_gate
from payload_app.types import Modality
from tests.detect.test_data_toy import make_toy_dataset
from tests.detect.test_models_support import tiny_detector

WET_SPAN_K, DRY_SPAN_K = 1.2, 18.0


def _with_spans(root: Path, wet: set[int]) -> Path:
    """Tag frame ``i`` of a toy dataset with a washed-out (``i in wet``) or clear thermal span."""
    manifest = json.loads((root / "manifest.json").read_text())
    for i, frame in enumerate(manifest["frames"]):
        frame["tags"]["thermal_span_k"] = WET_SPAN_K if i in wet else DRY_SPAN_K
    del manifest["frames"][-1]["tags"]["thermal_span_k"]  # an older set without the tag: kept whole
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


def test_gated_frames_get_exactly_the_without_thermal_predictions(tmp_path: Path) -> None:
    wet = {1, 2, 5}
    root = _with_spans(make_toy_dataset(tmp_path / "ds", n_frames=8), wet)
    index = DatasetIndex(root)
    dataset = DetectionDataset(index, index.stems, build_transform(train=False, input_size_hw=(64, 80)))
    model = tiny_detector().eval()
    for p in model.parameters():  # a non-trivial head so that blanking thermal changes the boxes
        torch.nn.init.normal_(p, std=0.05) if p.dim() > 1 else None
    model.roi_heads.score_thresh = 0.0

    def boxes(**kw: object) -> list[np.ndarray]:
        _, preds = predict_dataset(model, dataset, batch_size=3, **kw)  # type: ignore[arg-type]
        return [p.boxes_xyxy_px for p in preds]

    whole, blanked = boxes(), boxes(modality_mask=Modality.ALL & ~Modality.THERMAL)
    gated = boxes(frame_mask=thermal_washout_gate(3.0))
    assert any(not np.array_equal(a, b) for a, b in zip(whole, blanked, strict=True)), "blanking changed nothing"
    for i, got in enumerate(gated):
        want = blanked[i] if i in wet else whole[i]  # batches of 3 mix wet and dry frames
        np.testing.assert_allclose(got, want, atol=1e-4, err_msg=f"frame {i}")
    # a lost RGB camera on top: the gate narrows the call's own mask
    no_rgb = boxes(modality_mask=Modality.ALL & ~Modality.RGB)
    no_rgb_gated = boxes(modality_mask=Modality.ALL & ~Modality.RGB, frame_mask=thermal_washout_gate(3.0))
    np.testing.assert_allclose(no_rgb_gated[0], no_rgb[0], atol=1e-4)
    assert thermal_washout_gate(1.0)(index.records[index.stems[1]]) == Modality.ALL  # 1.2 K is above a 1 K gate


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_a_bad_gate_is_refused(bad: float) -> None:
    with pytest.raises(ValueError, match="must be finite and > 0"):
        thermal_washout_gate(bad)


def test_eval_cli_gates_washed_out_frames(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = _with_spans(make_toy_dataset(tmp_path / "ds", n_frames=6), {0, 3})
    run = tmp_path / "run"
    tiny = ["--preset", "test_tiny", "--device", "cpu", "--workers", "0", "--no-progress", "--no-tensorboard"]
    assert main(["train", "--data", str(root), "--out", str(run), *tiny, "--max-iters", "1",
                 "--input-size", "48x64"]) == 0
    ckpt = str(run / "best.pt")
    assert main(["eval", "--data", str(root), "--checkpoint", ckpt, "--split", "all",
                 "--thermal-min-span-k", "3"]) == 0
    report = json.loads((run / "eval_all_gated_3k.json").read_text())
    assert report["thermal_min_span_k"] == 3.0 and report["thermal_gated_frames"] == 2
    assert main(["eval", "--data", str(root), "--checkpoint", ckpt, "--split", "all", "--lost-sensors",
                 "--thermal-min-span-k", "3"]) == 0
    table = json.loads((run / "eval_all_lost_sensors_gated_3k.json").read_text())
    assert table["gated_frames"] == 2 and table["frames"] == 6
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["eval", "--data", str(root), "--checkpoint", ckpt, "--thermal-min-span-k", "-2"])
    assert "must be finite and > 0 K" in capsys.readouterr().err
