"""Checkpoint round trip and clear errors for bad checkpoint files."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from payload_app.detect import CheckpointError, load_checkpoint, save_checkpoint
from tests.detect.test_models_support import random_images, tiny_detector

MEAN5 = (0.45, 0.44, 0.40, 0.31, 0.07)
STD5 = (0.22, 0.21, 0.20, 0.12, 0.18)


def _saved(tmp_path: Path, **overrides: object) -> Path:
    model = tiny_detector(**overrides).eval()
    return save_checkpoint(
        tmp_path / "det.pt",
        model,
        model.config,
        normalization={"mean": MEAN5, "std": STD5},
        metrics={"map": 0.5},
        extra={"epoch": 3, "note": "tiny"},
    )


def test_round_trip_restores_weights_config_and_outputs(tmp_path: Path) -> None:
    model = tiny_detector(form="paper", fusion="cssa", fusion_options={"tau": 0.3}).eval()
    path = save_checkpoint(tmp_path / "d.pt", model, model.config, normalization=(MEAN5, STD5), metrics={"map": 0.5})
    loaded = load_checkpoint(path)
    assert loaded.config == model.config
    assert loaded.normalization.mean == pytest.approx(MEAN5)
    assert loaded.metrics == {"map": 0.5} and loaded.extra == {}
    assert not loaded.model.training
    images = random_images(1)
    with torch.inference_mode():
        a, b = model(images)[0], loaded.model(images)[0]
    assert torch.equal(a["boxes"], b["boxes"]) and torch.equal(a["scores"], b["scores"])


def test_extra_and_metrics_survive(tmp_path: Path) -> None:
    loaded = load_checkpoint(_saved(tmp_path))
    assert loaded.extra == {"epoch": 3, "note": "tiny"} and loaded.metrics == {"map": 0.5}


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "nope.pt")


def test_corrupt_file(tmp_path: Path) -> None:
    path = _saved(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(path)


def test_foreign_file(tmp_path: Path) -> None:
    path = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, path)
    with pytest.raises(CheckpointError, match="not a payload_app detector checkpoint"):
        load_checkpoint(path)


def test_incompatible_config(tmp_path: Path) -> None:
    path = _saved(tmp_path)
    payload = torch.load(path, weights_only=True)
    payload["config"]["backbone"] = "mit_b9"
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match="unknown backbone 'mit_b9'"):
        load_checkpoint(path)


def test_weights_not_matching_config(tmp_path: Path) -> None:
    path = _saved(tmp_path)
    payload = torch.load(path, weights_only=True)
    payload["config"]["stages"] = [1]
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match="weights do not match"):
        load_checkpoint(path)


def test_compact_checkpoint_halves_the_file_and_loads_as_fp32(tmp_path: Path) -> None:
    from payload_app.detect.checkpoint import compact_checkpoint

    src = _saved(tmp_path)
    dst = compact_checkpoint(src, tmp_path / "det16.pt")
    assert dst.stat().st_size < 0.6 * src.stat().st_size
    full, half = load_checkpoint(src), load_checkpoint(dst)
    assert half.config == full.config and half.metrics == full.metrics and half.extra == full.extra
    for (name, a), b in zip(full.model.state_dict().items(), half.model.state_dict().values(), strict=True):
        assert b.dtype == a.dtype, name
        if a.is_floating_point():
            assert torch.allclose(a, b, rtol=1e-3, atol=1e-4), name
