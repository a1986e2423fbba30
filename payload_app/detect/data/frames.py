"""One frame of the layout: YOLO label parsing, image headers and loading, frame names and conditions."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from payload_app.detect.data.layout import CLIP_REPORT_PX, MIN_BOX_SIDE_PX, NUM_CHANNELS, Condition
from payload_app.detect.data.report import DataIssue


@dataclass(frozen=True)
class FrameRecord:
    """One usable frame.

    ``boxes_xyxy_px``: (N, 4) float32 in pixels of the (H, W) image, clipped to it;
    ``labels``: (N,) int64 torchvision labels (YOLO class + 1); ``tags``: manifest tags.
    """

    stem: str
    image_path: Path
    height_px: int
    width_px: int
    boxes_xyxy_px: np.ndarray
    labels: np.ndarray
    tags: Mapping[str, Any] = field(default_factory=dict)

    @property
    def condition(self) -> Condition | None:
        return frame_condition(self.tags)


def frame_number(stem: str) -> int | None:
    """The integer in ``frame_00042`` style stems (last run of digits), else None."""
    digits = re.findall(r"\d+", stem)
    return int(digits[-1]) if digits else None


def frame_sort_key(stem: str) -> tuple[int, int, str]:
    n = frame_number(stem)
    return (0, n, stem) if n is not None else (1, 0, stem)


def frame_condition(tags: Mapping[str, Any]) -> Condition | None:
    """Day/night from lenient manifest tags.

    Accepted: ``{"time_of_day": "night"}`` (also keys ``condition``, ``illumination``,
    ``lighting``, ``daynight``, ``day_night``; values containing "night"/"dark" or
    "day"/"light"), ``{"night": true}``, ``{"is_night": true}``, ``{"day": true}``.
    """
    for key in ("night", "is_night"):
        if key in tags and isinstance(tags[key], bool | int):
            return "night" if tags[key] else "day"
    for key in ("day", "is_day"):
        if key in tags and isinstance(tags[key], bool | int):
            return "day" if tags[key] else "night"
    for key in ("time_of_day", "condition", "illumination", "lighting", "daynight", "day_night"):
        value = tags.get(key)
        if isinstance(value, str):
            v = value.strip().lower()
            if "night" in v or "dark" in v or v == "dusk":
                return "night"
            if "day" in v or "light" in v or v in ("noon", "dawn"):
                return "day"
    return None


def parse_yolo_labels(
    text: str,
    *,
    width_px: int,
    height_px: int,
    num_classes: int,
    source: str,
) -> tuple[np.ndarray, np.ndarray, list[DataIssue]]:
    """Parse YOLO lines into pixel boxes (xyxy, clipped) and torchvision labels.

    Returns ``(boxes (N, 4) float32, labels (N,) int64, issues)``. Bad lines are skipped,
    boxes partly outside the image are clipped (reported when more than ``CLIP_REPORT_PX``
    sticks out), boxes with less than
    ``MIN_BOX_SIDE_PX`` left inside are dropped; each case is an issue naming ``source``.
    """
    boxes: list[list[float]] = []
    labels: list[int] = []
    issues: list[DataIssue] = []
    for line_no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        where = f"{source}:{line_no}"
        fields = line.split()
        if len(fields) != 5:
            issues.append(DataIssue(where, "bad_label_line", f"expected 5 fields 'class xc yc w h', got {line!r}"))
            continue
        try:
            cls_f, xc, yc, w, h = (float(f) for f in fields)
        except ValueError:
            issues.append(DataIssue(where, "bad_label_line", f"non-numeric field in {line!r}"))
            continue
        if not all(math.isfinite(v) for v in (cls_f, xc, yc, w, h)):
            issues.append(DataIssue(where, "bad_label_line", f"non-finite value in {line!r}"))
            continue
        if cls_f != int(cls_f) or not 0 <= int(cls_f) < num_classes:
            issues.append(DataIssue(where, "unknown_class", f"class {fields[0]!r}; allowed 0..{num_classes - 1}"))
            continue
        x0, y0 = (xc - w / 2) * width_px, (yc - h / 2) * height_px
        x1, y1 = (xc + w / 2) * width_px, (yc + h / 2) * height_px
        cx0, cy0 = min(max(x0, 0.0), width_px), min(max(y0, 0.0), height_px)
        cx1, cy1 = min(max(x1, 0.0), width_px), min(max(y1, 0.0), height_px)
        if cx1 - cx0 < MIN_BOX_SIDE_PX or cy1 - cy0 < MIN_BOX_SIDE_PX:
            issues.append(DataIssue(where, "box_dropped", f"box {line!r} has < {MIN_BOX_SIDE_PX} px inside the image"))
            continue
        if max(abs(cx0 - x0), abs(cy0 - y0), abs(cx1 - x1), abs(cy1 - y1)) > CLIP_REPORT_PX:
            issues.append(DataIssue(where, "box_clipped", f"box {line!r} clipped to the image"))
        boxes.append([cx0, cy0, cx1, cy1])
        labels.append(int(cls_f) + 1)
    return (
        np.asarray(boxes, dtype=np.float32).reshape(-1, 4),
        np.asarray(labels, dtype=np.int64),
        issues,
    )


def read_image_header(path: Path) -> tuple[tuple[int, ...], np.dtype[Any]]:
    """Shape and dtype of a .npy file without reading it (raises on corrupt/truncated files)."""
    array = np.load(path, mmap_mode="r", allow_pickle=False)
    if not isinstance(array, np.ndarray):
        raise ValueError("not a single .npy array")
    return array.shape, array.dtype


def load_image(path: Path) -> np.ndarray:
    """The (H, W, 5) uint8 frame stored at ``path``; raises ``ValueError`` on bad content."""
    array = np.load(path, allow_pickle=False)
    if array.ndim != 3 or array.shape[2] != NUM_CHANNELS:
        raise ValueError(f"{path}: shape {array.shape}, expected (H, W, {NUM_CHANNELS})")
    if array.dtype != np.uint8:
        raise ValueError(f"{path}: dtype {array.dtype}, expected uint8")
    return array
