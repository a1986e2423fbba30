"""Export to TorchScript and ONNX (run by onnxruntime) with numeric parity against eager mode."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from payload_app.detect import save_checkpoint
from payload_app.detect.export import ExportError, check_parity, export_checkpoint, export_model, load_exported
from tests.detect.test_models_support import random_images, tiny_detector

H, W = 96, 128


@pytest.mark.parametrize(("fmt", "suffix"), [("torchscript", ".ts"), ("onnx", ".onnx")])
def test_export_parity_on_new_images(tmp_path: Path, fmt: str, suffix: str) -> None:
    model = tiny_detector().eval()
    path = export_model(model, fmt, tmp_path / f"det{suffix}", height=H, width=W)
    report = check_parity(model, path, random_images(2, H, W, seed=5))
    assert report.detections_eager > 0
    assert report.ok, report


def test_exported_channel_keep_masks_a_modality(tmp_path: Path) -> None:
    model = tiny_detector().eval()
    run = load_exported(export_model(model, "torchscript", tmp_path / "d.ts", height=H, width=W))
    image = random_images(1, H, W)[0].numpy()
    changed = image.copy()
    changed[3] = 1.0 - changed[3]
    keep = np.array([1, 1, 1, 0, 1], dtype=np.float32)
    assert np.array_equal(run(image, keep)[0], run(changed, keep)[0])
    with torch.inference_mode():
        eager = model([torch.from_numpy(image)], modality_mask=5)[0]["boxes"].numpy()
    assert np.allclose(run(image, keep)[0], eager, atol=1e-3)


def test_export_checkpoint_end_to_end(tmp_path: Path) -> None:
    model = tiny_detector().eval()
    ckpt = save_checkpoint(tmp_path / "c.pt", model, model.config, normalization=(model.normalization))
    report = export_checkpoint(ckpt, "onnx", tmp_path / "c.onnx", height=H, width=W, parity_images=1)
    assert report.parity_ok and report.out.is_file()


def test_export_errors(tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="unknown export format 'tflite'"):
        export_model(tiny_detector(), "tflite", tmp_path / "x")
    with pytest.raises(ExportError, match="not found"):
        load_exported(tmp_path / "missing.onnx")


def test_cli_export_model(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from payload_app.cli import main

    model = tiny_detector().eval()
    ckpt = save_checkpoint(tmp_path / "c.pt", model, model.config, normalization=model.normalization)
    out = tmp_path / "c.ts"
    argv = ["export-model", "--checkpoint", str(ckpt), "--format", "torchscript", "--out", str(out)]
    assert main([*argv, "--height", str(H), "--width", str(W)]) == 0
    assert '"parity_ok": true' in capsys.readouterr().out and out.is_file()
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    argv[2] = str(tmp_path / "bad.pt")
    assert main(argv) == 1
    assert "not a readable checkpoint" in capsys.readouterr().err


def test_parity_pairs_tied_detections_regardless_of_order() -> None:
    from payload_app.detect.export import matched_diffs

    boxes = np.array([[0, 0, 10, 10], [50, 50, 60, 70], [5, 5, 20, 20]], dtype=np.float32)
    scores = np.array([0.9, 0.5, 0.5], dtype=np.float32)
    order = [0, 2, 1]
    box_diff, score_diff = matched_diffs(boxes, scores, boxes[order] + 0.01, scores[order])
    assert box_diff == pytest.approx(0.01, abs=1e-4) and score_diff == 0.0
