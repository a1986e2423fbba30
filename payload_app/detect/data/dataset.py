"""The torch ``Dataset`` of one split (torchvision detection samples) and its collate function."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from payload_app.detect.data.frames import load_image
from payload_app.detect.data.index import DatasetIndex
from payload_app.detect.data.report import DataIssue

log = logging.getLogger(__name__)


Target = dict[str, torch.Tensor]


class DetectionDataset(Dataset[tuple[torch.Tensor, Target] | None]):
    """Frames of one split as torchvision detection samples.

    Item: ``(image, target)`` with ``image`` a (5, H, W) float32 tensor in [0, 1] and
    ``target`` = ``{"boxes": (N, 4) float32 xyxy px, "labels": (N,) int64,
    "image_id": () int64, "orig_size": (2,) int64 [H, W]}``, after ``transform``
    (see :mod:`payload_app.detect.augment`); ``None`` if the image cannot be read (reported in
    :attr:`runtime_issues` and logged; :func:`collate_detection` drops it). With loader
    worker processes such issues are logged by the worker but not collected here.
    """

    def __init__(
        self,
        index: DatasetIndex,
        stems: Sequence[str],
        transform: Any | None = None,
        *,
        seed: int = 0,
    ) -> None:
        unknown = [s for s in stems if s not in index.records]
        if unknown:
            raise KeyError(f"frames not in the dataset index: {unknown[:5]}")
        self.index = index
        self.stems = list(stems)
        self.transform = transform
        self.seed = seed
        self.epoch = 0
        self.runtime_issues: list[DataIssue] = []

    def set_epoch(self, epoch: int) -> None:
        """Changes the augmentation draw; set before creating the epoch's iterator."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.stems)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, Target] | None:
        record = self.index.records[self.stems[i]]
        try:
            array = load_image(record.image_path)
        except (OSError, ValueError, EOFError) as exc:
            issue = DataIssue(str(record.image_path), "corrupt_image", f"read failed mid-epoch: {exc}; skipped")
            self.runtime_issues.append(issue)
            log.warning("%s", issue)
            return None
        image = torch.from_numpy(np.ascontiguousarray(array.transpose(2, 0, 1))).float().div_(255.0)
        boxes = torch.from_numpy(record.boxes_xyxy_px.copy())
        labels = torch.from_numpy(record.labels.copy())
        if self.transform is not None:
            rng = np.random.default_rng([self.seed, self.epoch, i])
            image, boxes, labels = self.transform(image, boxes, labels, rng)
        target: Target = {
            "boxes": boxes.reshape(-1, 4).float(),
            "labels": labels.long(),
            "image_id": torch.tensor(i, dtype=torch.int64),
            "orig_size": torch.tensor([record.height_px, record.width_px], dtype=torch.int64),
        }
        return image, target


def collate_detection(
    batch: Sequence[tuple[torch.Tensor, Target] | None],
) -> tuple[list[torch.Tensor], list[Target]]:
    """Lists of images and targets (torchvision detection style), dropping unreadable items."""
    kept = [b for b in batch if b is not None]
    return [b[0] for b in kept], [b[1] for b in kept]
