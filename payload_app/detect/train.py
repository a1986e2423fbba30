"""Detector training: the paper's schedule, validation each epoch, checkpoints, logs, resume.

Defaults follow the paper (REFERENCE.md section 1): SGD momentum 0.9, weight decay 1e-4,
learning rate 0.02 per global batch of 16 (scaled linearly), 500-iteration linear warm-up
then cosine to zero, 15 epochs, AMP on CUDA. ``optimizer="adamw"`` (lr 1e-3) is the faster
choice for small CPU models. Outputs in ``out_dir``: ``last.pt`` (with optimizer, scheduler
and scaler state for ``resume``), ``best.pt`` (best validation mAP), ``epochs.csv`` (one row
per epoch), ``steps.csv`` (every ``log_every`` steps), ``tensorboard/``, ``curves.png``,
``dataset_report.txt`` and ``splits.json``. Under ``torchrun`` every rank trains its shard
(DistributedDataParallel); rank 0 validates, logs and writes files.

(Over 400 lines: one training loop whose checkpointing, logging and validation share its state.)
"""

from __future__ import annotations

import csv
import functools
import json
import logging
import math
import random
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field
from torch.utils.data import DataLoader
from tqdm import tqdm

from payload_app.detect import distributed as ddp
from payload_app.detect.augment import AugmentConfig, build_transform
from payload_app.detect.checkpoint import load_checkpoint, save_checkpoint
from payload_app.detect.data import (
    ChannelStats,
    DatasetIndex,
    DetectionDataset,
    NormalizationMode,
    SplitSpec,
    collate_detection,
    compute_channel_stats,
    resolve_splits,
)
from payload_app.detect.evaluate import METRIC_NAMES, EvalResult, evaluate_model
from payload_app.detect.model import TriModalFasterRCNN, build_from_config
from payload_app.detect.model_config import ModelConfig
from payload_app.settings_base import Settings, SettingsError, validate_mapping

log = logging.getLogger(__name__)

PAPER_BASE_LR = 0.02
PAPER_BASE_BATCH = 16
ADAMW_DEFAULT_LR = 1e-3
WARMUP_START_FACTOR = 1e-3
MAX_CONSECUTIVE_BAD_STEPS = 20


class TrainingError(RuntimeError):
    """Training cannot start or continue (bad data split, diverged loss, bad resume file)."""


class TrainConfigError(SettingsError):
    """Invalid training settings; ``problems`` holds one ``train: key = value: reason`` line each."""


class TrainConfig(Settings):
    """Schedule, data handling and outputs of one training run (model: :class:`ModelConfig`).

    A settings model like every other configuration (frozen, unknown keys refused, each bound
    checked by its field). ``batch_size`` is per process (default 2; the paper's global batch
    is 16: the shipped ablation grids set it). ``lr=None`` means 0.02 x global batch / 16 for
    SGD, 1e-3 for AdamW. ``max_iters`` caps the optimizer steps (the cosine then spans
    ``min(max_iters, epochs x steps per epoch)``). ``input_size_hw`` resizes frames (and boxes)
    before the model, e.g. (160, 208) on CPU; None keeps the native size. ``device`` is
    ``auto``, ``cpu``, ``cuda`` or ``cuda:N``. ``ddp_find_unused_parameters``: set it if DDP
    reports parameters without gradients. ``train_condition`` keeps only ``day`` or ``night``
    frames (manifest tags) in the train and val splits (the paper's day-only / night-only
    study); the test split is left whole. ``validate_every_epoch``: validation mAP after each
    epoch (best checkpoint).
    """

    data_dir: Path
    out_dir: Path
    epochs: int = Field(15, ge=1)
    max_iters: int | None = Field(None, ge=1)
    batch_size: int = Field(2, ge=1)
    workers: int = Field(2, ge=0)
    device: str = "auto"
    seed: int = 0
    optimizer: Literal["sgd", "adamw"] = "sgd"
    lr: float | None = Field(None, gt=0)
    momentum: float = Field(0.9, ge=0, lt=1)
    weight_decay: float = Field(1e-4, ge=0)
    warmup_iters: int = Field(500, ge=0)
    grad_clip_norm: float | None = Field(10.0, gt=0)
    amp: bool = True
    input_size_hw: tuple[int, int] | None = None
    train_condition: Literal["day", "night"] | None = None
    split: SplitSpec = Field(default_factory=SplitSpec)
    normalization: NormalizationMode = "paper"
    augment: AugmentConfig = Field(default_factory=AugmentConfig)
    validate_every_epoch: bool = True
    log_every: int = Field(10, ge=1)
    progress: bool = True
    tensorboard: bool = True
    resume: Path | None = None
    init_from: Path | None = None
    """Fine-tune: start from this checkpoint's weights, model config and normalization (a fresh
    schedule, unlike ``resume``); the model config given to :func:`train` is then ignored."""
    ddp_find_unused_parameters: bool = False

    def base_lr(self, world_size: int = 1) -> float:
        if self.lr is not None:
            return self.lr
        if self.optimizer == "adamw":
            return ADAMW_DEFAULT_LR
        return PAPER_BASE_LR * self.batch_size * world_size / PAPER_BASE_BATCH

    def to_dict(self) -> dict[str, Any]:
        """Primitives only (stored in checkpoints and ``train_config.json``)."""
        return self.model_dump(mode="json")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> TrainConfig:
        """Build from primitives (a grid file's ``[schedule]``, :meth:`to_dict` output).

        ``split`` and ``augment`` may be tables of :class:`SplitSpec` / :class:`AugmentConfig`
        fields. Raises :class:`TrainConfigError` (a ``ValueError``) naming each bad key, and for
        an unknown key the allowed ones.
        """
        allowed = set(cls.model_fields)
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise TrainConfigError([f"unknown training keys {unknown}; allowed: {', '.join(sorted(allowed))}"])
        for key, kind in (("split", SplitSpec), ("augment", AugmentConfig)):
            sub = data.get(key)
            if isinstance(sub, Mapping):
                known = {f.name for f in fields(kind)}
                bad = sorted(set(sub) - known)
                if bad:
                    raise TrainConfigError([f"unknown {key} keys {bad}; allowed: {', '.join(sorted(known))}"])
        return validate_mapping(cls, data, "train", TrainConfigError)


@dataclass(frozen=True)
class TrainResult:
    """Where the run ended: checkpoints, best validation mAP and per-epoch history."""

    out_dir: Path
    last_checkpoint: Path
    best_checkpoint: Path
    is_main: bool
    best_map: float | None
    steps: int
    history: tuple[dict[str, float], ...]


def warmup_cosine_factor(step: int, *, warmup_iters: int, total_iters: int) -> float:
    """LR multiplier: linear from 1e-3 to 1 over ``warmup_iters``, then cosine to 0 at ``total_iters``."""
    if warmup_iters > 0 and step < warmup_iters:
        alpha = step / warmup_iters
        return WARMUP_START_FACTOR * (1 - alpha) + alpha
    span = max(1, total_iters - warmup_iters)
    progress = min(1.0, (step - warmup_iters) / span)
    return 0.5 * (1.0 + math.cos(math.pi * progress))


def build_optimizer(model: torch.nn.Module, cfg: TrainConfig, world_size: int) -> torch.optim.Optimizer:
    params = [p for p in model.parameters() if p.requires_grad]
    lr = cfg.base_lr(world_size)
    if cfg.optimizer == "adamw":
        return torch.optim.AdamW(params, lr=lr, weight_decay=cfg.weight_decay)
    return torch.optim.SGD(params, lr=lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _metrics_row(result: EvalResult | None) -> dict[str, float]:
    if result is None:
        return {}
    row = {f"val_{k}": getattr(result.overall, k) for k in METRIC_NAMES}
    for condition, m in result.by_condition.items():
        row[f"val_{condition}_map"] = m.map
        row[f"val_{condition}_map50"] = m.map50
    return {k: (float("nan") if v is None else float(v)) for k, v in row.items()}


class _CsvLog:
    """Append rows to a CSV whose columns grow with the first rows' keys."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.rows: list[dict[str, Any]] = []
        if path.exists():
            with path.open(newline="") as f:
                self.rows = list(csv.DictReader(f))

    def append(self, row: Mapping[str, Any]) -> None:
        self.rows.append(dict(row))
        columns: list[str] = []
        for r in self.rows:
            columns += [k for k in r if k not in columns]
        tmp = self.path.with_suffix(".tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=columns)
            writer.writeheader()
            writer.writerows(self.rows)
        tmp.replace(self.path)


@dataclass
class _Progress:
    """Mutable loop state restored on resume."""

    epoch: int = 0
    step: int = 0
    best_map: float | None = None
    history: list[dict[str, float]] = field(default_factory=list)


def _restore(
    path: Path,
    cfg: TrainConfig,
    device: torch.device,
) -> tuple[TriModalFasterRCNN, ModelConfig, ChannelStats, dict[str, Any]]:
    loaded = load_checkpoint(path, map_location=device)
    state = loaded.extra.get("train_state")
    if not isinstance(state, dict):
        raise TrainingError(f"{path}: checkpoint has no training state (use a last.pt written by train)")
    stats = ChannelStats(
        tuple(loaded.normalization.mean),  # type: ignore[arg-type]
        tuple(loaded.normalization.std),  # type: ignore[arg-type]
        str(loaded.extra.get("normalization_mode", cfg.normalization)),
    )
    return loaded.model, loaded.config, stats, state


def train(model_config: ModelConfig, cfg: TrainConfig) -> TrainResult:
    """Train a detector on ``cfg.data_dir`` (see the module docstring for outputs).

    With ``cfg.resume`` set, the model config, normalization, optimizer, scheduler, scaler,
    epoch and step come from that checkpoint and ``model_config`` is ignored.
    Raises :class:`TrainingError` for an empty training split or a diverged loss.
    """
    ctx, device = ddp.init_distributed(cfg.device)
    try:
        return Trainer(model_config, cfg, ctx, device).run()
    finally:
        ddp.shutdown(ctx)


def select_splits(index: DatasetIndex, cfg: TrainConfig) -> dict[str, list[str]]:
    """Train/val/test stems per ``cfg.split``, train and val filtered by ``cfg.train_condition``."""
    splits = resolve_splits(index, cfg.split)
    if cfg.train_condition is not None:
        for name in ("train", "val"):
            splits[name] = [s for s in splits[name] if index.records[s].condition == cfg.train_condition]
    if not splits["train"]:
        raise TrainingError(f"{cfg.data_dir}: the training split is empty ({index.report().summary(5)})")
    return splits


def _initial_weights(path: Path) -> tuple[TriModalFasterRCNN, ModelConfig, ChannelStats]:
    """Model (float32, its weights), config and normalization of a checkpoint to fine-tune from."""
    from payload_app.detect.checkpoint import CheckpointError

    try:
        loaded = load_checkpoint(path)
    except (CheckpointError, OSError) as exc:
        raise TrainingError(f"init_from {path}: {exc}") from None
    model = loaded.model.float()
    mean, std = model.normalization
    stats = ChannelStats(tuple(mean), tuple(std), mode="checkpoint")  # type: ignore[arg-type]
    return model, loaded.config, stats


class Trainer:
    """One training run: data, model, optimizer and logs, built once; :meth:`run` loops.

    Rank 0 (the only rank when not distributed) validates, logs and writes files; every rank
    trains on its own shard of the training split.
    """

    def __init__(self, model_config: ModelConfig, cfg: TrainConfig, ctx: ddp.DistContext, device: torch.device):
        _seed_everything(cfg.seed)
        self.cfg, self.ctx, self.device = cfg, ctx, device
        self.out = Path(cfg.out_dir)
        if ctx.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
        self.index = DatasetIndex(cfg.data_dir)
        self.splits = select_splits(self.index, cfg)
        self.progress = _Progress()
        resume_state: dict[str, Any] | None = None
        if cfg.resume is not None:
            self.model, model_config, self.stats, resume_state = _restore(Path(cfg.resume), cfg, device)
            self.progress = _Progress(
                int(resume_state["epoch"]) + 1,
                int(resume_state["step"]),
                resume_state.get("best_map"),
                list(resume_state.get("history", [])),
            )
            log.info("resuming from %s at epoch %d, step %d", cfg.resume, self.progress.epoch, self.progress.step)
        elif cfg.init_from is not None:
            self.model, model_config, self.stats = _initial_weights(Path(cfg.init_from))
            log.info("fine-tuning from %s (its config and normalization)", cfg.init_from)
        else:
            self.stats = compute_channel_stats(self.index, self.splits["train"], mode=cfg.normalization, seed=cfg.seed)
            self.model = build_from_config(model_config)
            self.model.set_normalization(self.stats.mean5, self.stats.std5)
        self.model_config = model_config
        self.model.to(device)
        self._build_data()
        self._build_optimization(resume_state)
        self.epochs_csv = _CsvLog(self.out / "epochs.csv") if ctx.is_main else None
        self.steps_csv = _CsvLog(self.out / "steps.csv") if ctx.is_main else None
        self.writer: Any = None
        if ctx.is_main and cfg.tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(self.out / "tensorboard"))
        if ctx.is_main:
            self._write_run_description()
        self.bad_steps = 0

    # -- set-up ---------------------------------------------------------------------------------

    def _build_data(self) -> None:
        cfg = self.cfg
        train_tf = build_transform(
            train=True,
            input_size_hw=cfg.input_size_hw,
            augment=cfg.augment,
            modalities=tuple(self.model_config.modalities),
            fill5=self.stats.mean5,
        )
        self.train_set = DetectionDataset(self.index, self.splits["train"], train_tf, seed=cfg.seed)
        self.val_set = DetectionDataset(
            self.index, self.splits["val"], build_transform(train=False, input_size_hw=cfg.input_size_hw)
        )
        self.sampler = ddp.train_sampler(self.train_set, self.ctx, cfg.seed)
        self.loader = DataLoader(
            self.train_set,
            batch_size=cfg.batch_size,
            sampler=self.sampler,
            num_workers=cfg.workers,
            collate_fn=collate_detection,
            drop_last=len(self.train_set) >= cfg.batch_size * self.ctx.world_size,
        )
        self.steps_per_epoch = max(1, len(self.loader))
        self.total_iters = cfg.epochs * self.steps_per_epoch
        if cfg.max_iters is not None:
            self.total_iters = min(self.total_iters, cfg.max_iters)
        self.n_epochs = math.ceil(self.total_iters / self.steps_per_epoch)

    def _build_optimization(self, resume_state: Mapping[str, Any] | None) -> None:
        cfg = self.cfg
        self.net = ddp.wrap_model(
            self.model, self.ctx, self.device, find_unused_parameters=cfg.ddp_find_unused_parameters
        )
        self.optimizer = build_optimizer(self.net, cfg, self.ctx.world_size)
        warmup = min(cfg.warmup_iters, self.total_iters)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, functools.partial(warmup_cosine_factor, warmup_iters=warmup, total_iters=self.total_iters)
        )
        self.use_amp = cfg.amp and self.device.type == "cuda"
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.use_amp)
        if resume_state is not None:
            self.optimizer.load_state_dict(resume_state["optimizer"])
            self.scheduler.load_state_dict(resume_state["scheduler"])
            if self.use_amp and resume_state.get("scaler"):
                self.scaler.load_state_dict(resume_state["scaler"])

    def _write_run_description(self) -> None:
        report = self.index.report()
        (self.out / "dataset_report.txt").write_text(report.summary(max_lines=200) + "\n")
        (self.out / "splits.json").write_text(json.dumps(self.splits, indent=1) + "\n")
        description = {
            "train": self.cfg.to_dict(),
            "model": self.model_config.to_dict(),
            "normalization": self.stats.to_dict(),
        }
        (self.out / "train_config.json").write_text(json.dumps(description, indent=2) + "\n")
        log.info("%s", report.summary(max_lines=10))
        log.info("splits: %s; %d steps of %d images per process", {k: len(v) for k, v in self.splits.items()},
                 self.total_iters, self.cfg.batch_size)  # fmt: skip

    # -- loop -----------------------------------------------------------------------------------

    def run(self) -> TrainResult:
        try:
            for epoch in range(self.progress.epoch, self.n_epochs):
                if self.progress.step >= self.total_iters:
                    break
                summary = self._train_epoch(epoch)
                ddp.barrier(self.ctx)
                if self.ctx.is_main:
                    self._end_epoch(epoch, summary)
                ddp.barrier(self.ctx)
        finally:
            if self.writer is not None:
                self.writer.close()
        p = self.progress
        p.best_map, p.history = ddp.broadcast_object((p.best_map, p.history), self.ctx)
        if self.ctx.is_main:
            self._plot()
        return TrainResult(
            out_dir=self.out,
            last_checkpoint=self.out / "last.pt",
            best_checkpoint=self.out / "best.pt",
            is_main=self.ctx.is_main,
            best_map=p.best_map,
            steps=p.step,
            history=tuple(p.history),
        )

    def _train_epoch(self, epoch: int) -> dict[str, float]:
        """One pass over this rank's shard; returns mean losses (all ranks), time and rate."""
        self.net.train()
        ddp.set_sampler_epoch(self.sampler, epoch, self.cfg.seed)
        self.train_set.set_epoch(epoch)
        sums: dict[str, float] = {}
        counted = images_seen = 0
        t_epoch = time.perf_counter()
        bar = tqdm(
            self.loader,
            desc=f"epoch {epoch + 1}/{self.n_epochs}",
            disable=not (self.cfg.progress and self.ctx.is_main),
            dynamic_ncols=True,
            leave=False,
        )
        for images, targets in bar:
            if self.progress.step >= self.total_iters:
                break
            if not images:
                continue
            t_step = time.perf_counter()
            values = self._step(images, targets)
            if values is None:
                continue
            for k, v in values.items():
                sums[k] = sums.get(k, 0.0) + v
            counted += 1
            images_seen += len(images) * self.ctx.world_size
            rate = len(images) * self.ctx.world_size / max(1e-9, time.perf_counter() - t_step)
            lr = self.scheduler.get_last_lr()[0]
            bar.set_postfix(loss=f"{values['loss']:.3f}", img_s=f"{rate:.1f}", lr=f"{lr:.2e}")
            if self.progress.step % self.cfg.log_every == 0 or self.progress.step == self.total_iters:
                self._log_step(epoch, values, rate)
        bar.close()
        epoch_s = time.perf_counter() - t_epoch
        means = ddp.mean_across_ranks({k: v / max(1, counted) for k, v in sums.items()}, self.ctx, self.device)
        return {
            "epoch_s": epoch_s,
            "images_per_s": images_seen / max(1e-9, epoch_s),
            **{f"train_{k}": v for k, v in means.items()},
        }

    def _step(self, images: list[torch.Tensor], targets: list[dict[str, torch.Tensor]]) -> dict[str, float] | None:
        """One optimizer step; None when the loss was not finite (step skipped)."""
        images = [im.to(self.device, non_blocking=True) for im in images]
        targets = [{k: v.to(self.device) for k, v in t.items()} for t in targets]
        with torch.autocast(self.device.type, dtype=torch.float16, enabled=self.use_amp):
            loss_dict = self.net(images, targets)
        loss = torch.stack([v for v in loss_dict.values()]).sum()
        self.optimizer.zero_grad(set_to_none=True)
        if not torch.isfinite(loss):
            self._skip_step(f"non-finite loss {float(loss.detach())}")
            return None
        self.scaler.scale(loss).backward()
        grad_norm: torch.Tensor | None = None
        if self.cfg.grad_clip_norm is not None:
            self.scaler.unscale_(self.optimizer)
            grad_norm = torch.nn.utils.clip_grad_norm_(self.net.parameters(), self.cfg.grad_clip_norm)
        if not self.scaler.is_enabled():  # (with AMP the scaler skips such steps and lowers its scale itself)
            if grad_norm is None:
                grad_norm = torch.nn.utils.clip_grad_norm_(self.net.parameters(), math.inf)
            if not torch.isfinite(grad_norm):  # one such step would make every weight NaN
                self.optimizer.zero_grad(set_to_none=True)
                self._skip_step(f"non-finite gradient norm {float(grad_norm)}")
                return None
        self.bad_steps = 0
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.scheduler.step()
        self.progress.step += 1
        return {"loss": float(loss.detach()), **{k: float(v.detach()) for k, v in loss_dict.items()}}

    def _skip_step(self, why: str) -> None:
        """Count a skipped step; :class:`TrainingError` after ``MAX_CONSECUTIVE_BAD_STEPS`` in a row."""
        self.bad_steps += 1
        log.warning("step %d: %s; step skipped", self.progress.step, why)
        if self.bad_steps >= MAX_CONSECUTIVE_BAD_STEPS:
            raise TrainingError(f"training diverged: {self.bad_steps} consecutive steps skipped (the last: {why}); "
                                "lower the lr or check the model's numerics")

    def _log_step(self, epoch: int, values: dict[str, float], rate: float) -> None:
        values = ddp.mean_across_ranks(values, self.ctx, self.device)
        lr = self.scheduler.get_last_lr()[0]
        step = self.progress.step
        if self.steps_csv is not None:
            self.steps_csv.append({"step": step, "epoch": epoch + 1, "lr": lr, "images_per_s": rate, **values})
        if self.writer is not None:
            for k, v in values.items():
                self.writer.add_scalar(f"train/{k}", v, step)
            self.writer.add_scalar("train/lr", lr, step)
            self.writer.add_scalar("train/images_per_s", rate, step)

    # -- end of epoch (rank 0) ---------------------------------------------------------------

    def _end_epoch(self, epoch: int, summary: dict[str, float]) -> None:
        result = None
        if self.cfg.validate_every_epoch and len(self.val_set):
            result = evaluate_model(self.model, self.val_set, device=self.device, batch_size=self.cfg.batch_size)
        row: dict[str, float] = {
            "epoch": float(epoch + 1),
            "step": float(self.progress.step),
            "lr": float(self.scheduler.get_last_lr()[0]),
            **summary,
            **_metrics_row(result),
        }
        self.progress.history.append(row)
        assert self.epochs_csv is not None
        self.epochs_csv.append(row)
        if self.writer is not None:
            for k, v in row.items():
                if k.startswith("val_") and math.isfinite(v):
                    self.writer.add_scalar(f"val/{k[4:]}", v, self.progress.step)
            self.writer.flush()
        current = None if result is None else result.overall.map
        improved = current is not None and (self.progress.best_map is None or current > self.progress.best_map)
        if improved:
            self.progress.best_map = current
        # Without validation the newest weights are the best we know of.
        self._save_checkpoints(epoch, row, write_best=improved or result is None)
        log.info(
            "epoch %d/%d: loss %.4f, val mAP %s, %.1f images/s",
            epoch + 1,
            self.n_epochs,
            summary.get("train_loss", float("nan")),
            "n/a" if current is None else f"{100 * current:.2f}",
            summary["images_per_s"],
        )

    def _save_checkpoints(self, epoch: int, row: Mapping[str, float], *, write_best: bool) -> None:
        metrics = {k: v for k, v in row.items() if math.isfinite(v)}
        extra = {
            "normalization_mode": self.stats.mode,
            "train_config": self.cfg.to_dict(),
            "data_dir": str(self.cfg.data_dir),
            "epoch": epoch,
        }
        state = {
            "epoch": epoch,
            "step": self.progress.step,
            "best_map": self.progress.best_map,
            "history": self.progress.history,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict() if self.use_amp else {},
        }
        norm = (self.stats.mean5, self.stats.std5)
        save_checkpoint(
            self.out / "last.pt", self.model, self.model_config, normalization=norm, metrics=metrics,
            extra={**extra, "train_state": state},
        )  # fmt: skip
        best = self.out / "best.pt"
        if write_best or not best.exists():
            save_checkpoint(best, self.model, self.model_config, normalization=norm, metrics=metrics, extra=extra)

    def _plot(self) -> None:
        from payload_app.detect.plots import plot_training_curves

        try:
            plot_training_curves(self.out, self.out / "curves.png")
        except (OSError, ValueError) as exc:
            log.warning("training curves not plotted: %s", exc)
