"""Training on a handful of generated frames: the loss falls, checkpoints load and resume."""

from __future__ import annotations

import csv
import itertools
import json
import math
from pathlib import Path

import pytest
import torch

from payload_app.detect.augment import AugmentConfig
from payload_app.detect.checkpoint import load_checkpoint
from payload_app.detect.data import SplitSpec
from payload_app.detect.train import TrainConfig, TrainingError, train, warmup_cosine_factor
from tests.detect.test_data_toy import make_toy_dataset
from tests.detect.tiny import tiny_cpu_config


def _cfg(data: Path, out: Path, **kw: object) -> TrainConfig:
    base: dict[str, object] = dict(
        data_dir=data,
        out_dir=out,
        epochs=1,
        batch_size=2,
        workers=0,
        device="cpu",
        optimizer="adamw",
        lr=2e-3,
        warmup_iters=2,
        split=SplitSpec("random", fractions=(0.75, 0.25, 0.0)),
        augment=AugmentConfig(enabled=False),
        log_every=1,
        progress=False,
        tensorboard=False,
    )
    base.update(kw)
    return TrainConfig(**base)  # type: ignore[arg-type]


def _steps(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_schedule_is_linear_warmup_then_cosine() -> None:
    f = [warmup_cosine_factor(s, warmup_iters=10, total_iters=110) for s in range(111)]
    assert f[0] == pytest.approx(1e-3) and f[5] == pytest.approx(0.5005) and f[10] == pytest.approx(1.0)
    assert f[60] == pytest.approx(0.5) and f[110] == pytest.approx(0.0, abs=1e-12)
    assert all(a >= b for a, b in itertools.pairwise(f[10:]))
    cfg = TrainConfig(data_dir=Path("d"), out_dir=Path("o"), batch_size=4)
    assert cfg.base_lr() == pytest.approx(0.005)  # 0.02 x 4/16
    assert cfg.base_lr(world_size=4) == pytest.approx(0.02)


def test_loss_decreases_and_checkpoint_is_complete(tmp_path: Path) -> None:
    data = make_toy_dataset(tmp_path / "ds", n_frames=8)
    torch.manual_seed(0)
    # One batch of all 6 training frames, no augmentation: the same batch 12 times.
    result = train(tiny_cpu_config(), _cfg(data, tmp_path / "run", epochs=12, batch_size=6, tensorboard=True))
    losses = [float(r["loss"]) for r in _steps(tmp_path / "run" / "steps.csv")]
    assert len(losses) == 12
    assert sum(losses[-3:]) / 3 < 0.7 * sum(losses[:3]) / 3
    assert result.steps == 12 and len(result.history) == 12
    assert math.isfinite(result.history[-1]["val_map"])
    ckpt = load_checkpoint(result.best_checkpoint)
    assert ckpt.config.backbone == "mit_tiny"
    mean, std = ckpt.normalization.mean, ckpt.normalization.std
    assert mean[:3] == pytest.approx((0.485, 0.456, 0.406)) and 0.1 < mean[3] < 0.5 and std[4] > 0
    assert "val_map" in ckpt.metrics and "train_state" not in ckpt.extra
    last = load_checkpoint(result.last_checkpoint)
    assert last.extra["train_state"]["step"] == 12
    for name in ("epochs.csv", "steps.csv", "curves.png", "dataset_report.txt", "splits.json", "train_config.json"):
        assert (tmp_path / "run" / name).exists(), name
    assert list((tmp_path / "run" / "tensorboard").glob("events.out.tfevents.*"))
    splits = json.loads((tmp_path / "run" / "splits.json").read_text())
    assert len(splits["train"]) == 6 and len(splits["val"]) == 2


def test_resume_continues_from_last_checkpoint(tmp_path: Path) -> None:
    data = make_toy_dataset(tmp_path / "ds", n_frames=6)
    first = train(tiny_cpu_config(), _cfg(data, tmp_path / "run", epochs=1, max_iters=None))
    assert first.steps == 2
    resumed = train(
        tiny_cpu_config(backbone="mit_small"),  # ignored: the checkpoint's config wins
        _cfg(data, tmp_path / "run", epochs=2, resume=first.last_checkpoint),
    )
    assert resumed.steps == 4 and len(resumed.history) == 2
    assert [r["epoch"] for r in resumed.history] == [1.0, 2.0]
    assert load_checkpoint(resumed.last_checkpoint).config.backbone == "mit_tiny"
    assert [int(r["step"]) for r in _steps(tmp_path / "run" / "steps.csv")] == [1, 2, 3, 4]


def test_max_iters_caps_the_run_and_bad_inputs_fail_clearly(tmp_path: Path) -> None:
    data = make_toy_dataset(tmp_path / "ds", n_frames=6)
    capped = train(tiny_cpu_config(), _cfg(data, tmp_path / "cap", epochs=5, max_iters=3, validate_every_epoch=False))
    assert capped.steps == 3 and capped.best_map is None
    with pytest.raises(ValueError, match="batch_size"):
        _cfg(data, tmp_path / "x", batch_size=0)
    with pytest.raises(ValueError, match="optimizer"):
        _cfg(data, tmp_path / "x", optimizer="lbfgs")
    (data / "train.txt").write_text("frame_99999\n")
    with pytest.raises(TrainingError, match="training split is empty"):
        train(tiny_cpu_config(), _cfg(data, tmp_path / "empty", split=SplitSpec("files")))
    with pytest.raises(TrainingError, match="no training state"):
        train(tiny_cpu_config(), _cfg(data, tmp_path / "r", split=SplitSpec("random"), resume=capped.best_checkpoint))


def test_fine_tune_starts_from_the_checkpoint_weights_and_normalization(tmp_path: Path) -> None:
    data = make_toy_dataset(tmp_path / "ds", n_frames=8)
    torch.manual_seed(0)
    first = train(tiny_cpu_config(), _cfg(data, tmp_path / "a", epochs=1, batch_size=6))
    start = load_checkpoint(first.last_checkpoint)
    # lr ~ 0: the fine-tuned weights stay those of the checkpoint (a fresh init would not)
    tuned = train(tiny_cpu_config(fpn_channels=16), _cfg(data, tmp_path / "b", epochs=1, batch_size=6, lr=1e-12,
                                                         init_from=first.last_checkpoint))
    after = load_checkpoint(tuned.last_checkpoint)
    assert after.config == start.config  # the checkpoint's config, not the one passed
    assert after.normalization.mean == pytest.approx(start.normalization.mean)
    a, b = dict(start.model.named_parameters()), dict(after.model.named_parameters())
    assert all(torch.allclose(a[k].float(), b[k].float(), atol=1e-5) for k in a)
    with pytest.raises(TrainingError, match="init_from"):
        train(tiny_cpu_config(), _cfg(data, tmp_path / "c", init_from=tmp_path / "missing.pt"))


@pytest.mark.parametrize("poisoned_steps", [1, 10**6])
def test_a_non_finite_gradient_skips_its_step_instead_of_poisoning_the_weights(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, poisoned_steps: int) -> None:
    """An inf gradient (seen with BiTE-only fusion on raw streams) would make every weight NaN
    after clipping: the step is skipped; only a run of such steps ends the training."""
    import payload_app.detect.train as train_module

    build = train_module.build_from_config
    backward_calls = [0]

    def poisoned(config: object) -> torch.nn.Module:
        model = build(config)  # type: ignore[arg-type]
        first = next(model.parameters())

        def hook(grad: torch.Tensor) -> torch.Tensor:
            backward_calls[0] += 1
            return grad * math.inf if backward_calls[0] <= poisoned_steps else grad

        first.register_hook(hook)
        return model

    monkeypatch.setattr(train_module, "build_from_config", poisoned)
    monkeypatch.setattr(train_module, "MAX_CONSECUTIVE_BAD_STEPS", 3)
    data = make_toy_dataset(tmp_path / "ds", n_frames=6)
    cfg = _cfg(data, tmp_path / "run", epochs=3, validate_every_epoch=False)
    if poisoned_steps > 1:
        with pytest.raises(TrainingError, match=r"3 consecutive steps skipped.*non-finite gradient norm"):
            train(tiny_cpu_config(), cfg)
        return
    result = train(tiny_cpu_config(), cfg)
    assert "non-finite gradient norm inf; step skipped" in caplog.text
    assert result.steps == 5  # 6 batches, the first skipped
    weights = load_checkpoint(result.last_checkpoint).model.state_dict()
    assert all(torch.isfinite(v).all() for v in weights.values() if v.is_floating_point())
