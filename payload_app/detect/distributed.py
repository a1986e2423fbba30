"""Multi-process training support for ``torchrun``: process group, DDP wrapping, samplers.

``torchrun --nproc_per_node N -m payload_app train ...`` sets ``RANK``, ``WORLD_SIZE`` and
``LOCAL_RANK``; without them everything here degrades to one process with no process group.
The backend is NCCL on CUDA and gloo on CPU (what the CPU tests use).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import Dataset, DistributedSampler, RandomSampler, Sampler

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DistContext:
    """Where this process sits: ``rank`` of ``world_size``; ``backend`` None when not distributed."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None

    @property
    def is_distributed(self) -> bool:
        return self.backend is not None and self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def resolve_device(request: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> ``cuda:<local_rank>`` when CUDA is available, else ``cpu``; else as given.

    Raises ``ValueError`` for a CUDA device on a machine without CUDA.
    """
    if request == "auto":
        return torch.device(f"cuda:{local_rank}") if torch.cuda.is_available() else torch.device("cpu")
    device = torch.device(request)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {request!r} requested but CUDA is not available; use 'cpu' or 'auto'")
    if device.type == "cuda" and device.index is None:
        device = torch.device(f"cuda:{local_rank}")
    return device


def init_distributed(device_request: str = "auto") -> tuple[DistContext, torch.device]:
    """Join the ``torchrun`` process group if the environment describes one; pick the device."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = resolve_device(device_request, local_rank)
    if world_size <= 1:
        return DistContext(), device
    backend = "nccl" if device.type == "cuda" else "gloo"
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group(backend=backend)
    log.info("distributed: rank %d/%d (local %d), backend %s, device %s", rank, world_size, local_rank, backend, device)
    return DistContext(rank, world_size, local_rank, backend), device


def wrap_model(
    model: nn.Module, ctx: DistContext, device: torch.device, *, find_unused_parameters: bool = True
) -> nn.Module:
    """``DistributedDataParallel`` around ``model`` when distributed, else ``model`` itself.

    ``find_unused_parameters`` defaults to True: with modality masking or proposal-free
    batches some parameters receive no gradient in a step.
    """
    if not ctx.is_distributed:
        return model
    ids = [device.index] if device.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=ids, find_unused_parameters=find_unused_parameters)


def unwrap(model: nn.Module) -> nn.Module:
    """The module inside a DDP wrapper (or ``model``)."""
    return model.module if isinstance(model, DistributedDataParallel) else model


def train_sampler(dataset: Dataset[Any], ctx: DistContext, seed: int) -> Sampler[int]:
    """Shuffling sampler: each rank sees its own shard when distributed; call ``set_epoch``."""
    if ctx.is_distributed:
        return DistributedSampler(dataset, num_replicas=ctx.world_size, rank=ctx.rank, shuffle=True, seed=seed)
    generator = torch.Generator()
    generator.manual_seed(seed)
    return RandomSampler(dataset, generator=generator)  # type: ignore[arg-type]


def set_sampler_epoch(sampler: Sampler[int], epoch: int, seed: int) -> None:
    """Reshuffle for ``epoch`` (deterministic given ``seed``)."""
    if isinstance(sampler, DistributedSampler):
        sampler.set_epoch(epoch)
    elif isinstance(sampler, RandomSampler) and sampler.generator is not None:
        sampler.generator.manual_seed(seed * 1000 + epoch)


def mean_across_ranks(values: dict[str, float], ctx: DistContext, device: torch.device) -> dict[str, float]:
    """Average scalar metrics over all ranks (identity when not distributed)."""
    if not ctx.is_distributed or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=device)
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return {k: float(v) / ctx.world_size for k, v in zip(keys, t.tolist(), strict=True)}


def broadcast_object(obj: Any, ctx: DistContext) -> Any:
    """``obj`` from rank 0 on every rank."""
    if not ctx.is_distributed:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def barrier(ctx: DistContext) -> None:
    if ctx.is_distributed:
        dist.barrier()


def shutdown(ctx: DistContext) -> None:
    """Leave the process group (safe to call when not distributed)."""
    if ctx.is_distributed and dist.is_initialized():
        dist.destroy_process_group()
