"""The paper's dataset layout: reading, validation, splits, normalization statistics.

Layout (one directory ``DIR``)::

    DIR/images/frame_NNNNN.npy   (H, W, 5) uint8: RGB 0-2, thermal 3, event 4
    DIR/labels/frame_NNNNN.txt   YOLO lines "class xc yc w h", normalized to [0, 1]
    DIR/train.txt, val.txt, test.txt   optional: one frame per line (stem or path)
    DIR/manifest.json            optional: per-frame tags (day/night, sequence)

Scanning validates every frame once (image header via a memory map, labels fully) and
collects every problem in a :class:`DatasetReport` naming the file; bad frames are skipped,
bad boxes clipped or dropped, so an epoch never crashes on bad data. Boxes are held in
pixels of the image plane (u right, v down, xyxy, pixel edges: a box covering the whole image
is ``[0, 0, W, H]``). YOLO class ``k`` becomes torchvision label ``k + 1`` (0 is background).
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch.utils.data import Dataset

log = logging.getLogger(__name__)

NUM_CHANNELS = 5
SPLIT_NAMES: tuple[str, ...] = ("train", "val", "test")
IMAGENET_MEAN_RGB: tuple[float, float, float] = (0.485, 0.456, 0.406)
IMAGENET_STD_RGB: tuple[float, float, float] = (0.229, 0.224, 0.225)
MIN_BOX_SIDE_PX = 1.0
CLIP_REPORT_PX = 0.5
"""Boxes sticking out by less than this (rounding of normalized labels) are clipped silently."""

Condition = Literal["day", "night"]


# --------------------------------------------------------------------------------------------
# Report


@dataclass(frozen=True)
class DataIssue:
    """One problem found in the dataset: which file, what kind, and details."""

    path: str
    kind: str
    detail: str

    def __str__(self) -> str:
        return f"{self.path}: {self.kind}: {self.detail}"


ISSUE_KINDS: tuple[str, ...] = (
    "missing_label_file",  # image without label file (frame skipped or kept empty)
    "orphan_label_file",  # label file without image (ignored)
    "corrupt_image",  # np.load failed / truncated file (frame skipped)
    "bad_image_shape",  # not (H, W, 5) (frame skipped)
    "bad_image_dtype",  # not uint8 (frame skipped)
    "unreadable_label_file",  # I/O or decoding error (frame skipped)
    "bad_label_line",  # wrong field count, non-numeric, non-finite (line skipped)
    "unknown_class",  # class id outside 0..num_classes-1 (line skipped)
    "box_clipped",  # box partly outside the image (clipped)
    "box_dropped",  # box outside the image or degenerate (dropped)
    "empty_labels",  # label file with no boxes (frame kept as a negative)
    "unknown_split_entry",  # a split file names a frame that is not usable
    "bad_manifest",  # manifest unreadable or of an unknown shape (tags ignored)
)


@dataclass(frozen=True)
class DatasetReport:
    """Summary of a dataset scan: what was found, what is usable, and every issue."""

    root: str
    frames_found: int
    frames_usable: int
    boxes_usable: int
    issues: tuple[DataIssue, ...] = ()

    def counts(self) -> dict[str, int]:
        """Number of issues per kind (only kinds that occurred)."""
        return dict(Counter(issue.kind for issue in self.issues))

    def summary(self, max_lines: int = 20) -> str:
        lines = [
            f"dataset {self.root}: {self.frames_usable}/{self.frames_found} frames usable, {self.boxes_usable} boxes"
        ]
        for kind, n in sorted(self.counts().items()):
            lines.append(f"  {kind}: {n}")
        for issue in self.issues[:max_lines]:
            lines.append(f"  - {issue}")
        if len(self.issues) > max_lines:
            lines.append(f"  ... {len(self.issues) - max_lines} more issues")
        return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# Frames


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


def _sort_key(stem: str) -> tuple[int, int, str]:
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


def _read_image_header(path: Path) -> tuple[tuple[int, ...], np.dtype[Any]]:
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


def _read_manifest(root: Path, issues: list[DataIssue]) -> dict[str, dict[str, Any]]:
    """Per-stem tags from ``manifest.json``; lenient about its shape.

    Accepted: ``{"frames": [{"stem"|"file"|"image"|"name": ..., "tags": {...}, ...}]}``,
    ``{"frames": {stem: {...}}}``, a top-level list of such entries, or ``{stem: {...}}``.
    An entry's tags are its ``tags`` mapping merged with its other scalar fields.
    """
    path = root / "manifest.json"
    if not path.exists():
        return {}
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        issues.append(DataIssue(str(path), "bad_manifest", f"cannot read: {exc}"))
        return {}
    frames: Any = doc.get("frames", doc) if isinstance(doc, dict) else doc
    entries: list[tuple[str | None, Any]]
    if isinstance(frames, dict):
        entries = [(str(k), v) for k, v in frames.items()]
    elif isinstance(frames, list):
        entries = [(None, v) for v in frames]
    else:
        issues.append(DataIssue(str(path), "bad_manifest", f"unexpected top-level {type(frames).__name__}"))
        return {}
    tags_by_stem: dict[str, dict[str, Any]] = {}
    for key, entry in entries:
        if not isinstance(entry, dict):
            continue
        name = key
        for name_key in ("stem", "file", "image", "name", "frame"):
            if isinstance(entry.get(name_key), str):
                name = entry[name_key]
                break
        if name is None:
            continue
        tags = {k: v for k, v in entry.items() if isinstance(v, str | int | float | bool)}
        if isinstance(entry.get("tags"), dict):
            tags.update(entry["tags"])
        tags_by_stem[Path(name).stem] = tags
    if entries and not tags_by_stem:
        issues.append(DataIssue(str(path), "bad_manifest", "no entry names a frame"))
    return tags_by_stem


class DatasetIndex:
    """A validated index of one dataset directory.

    Args:
        root: the dataset directory (``images/``, ``labels/``, optional split files, manifest).
        num_classes: number of foreground YOLO classes (ids ``0..num_classes-1``).
        missing_labels: ``"skip"`` drops images without a label file; ``"empty"`` keeps them
            as negatives. Either way each one is reported.
        expected_hw: if given, frames of another (H, W) are skipped as ``bad_image_shape``.
    """

    def __init__(
        self,
        root: str | Path,
        *,
        num_classes: int = 1,
        missing_labels: Literal["skip", "empty"] = "skip",
        expected_hw: tuple[int, int] | None = None,
    ) -> None:
        self.root = Path(root)
        if num_classes < 1:
            raise ValueError(f"num_classes={num_classes}; must be >= 1")
        if missing_labels not in ("skip", "empty"):
            raise ValueError(f"missing_labels={missing_labels!r}; allowed 'skip' or 'empty'")
        images_dir = self.root / "images"
        if not images_dir.is_dir():
            raise FileNotFoundError(f"{images_dir}: no images/ directory (expected DIR/images/*.npy)")
        self.num_classes = num_classes
        issues: list[DataIssue] = []
        tags_by_stem = _read_manifest(self.root, issues)
        labels_dir = self.root / "labels"
        image_paths = sorted(images_dir.glob("*.npy"), key=lambda p: _sort_key(p.stem))
        image_stems = {p.stem for p in image_paths}
        if labels_dir.is_dir():
            for orphan in sorted(labels_dir.glob("*.txt")):
                if orphan.stem not in image_stems:
                    issues.append(DataIssue(str(orphan), "orphan_label_file", "no matching image; ignored"))
        records: dict[str, FrameRecord] = {}
        for image_path in image_paths:
            record = self._scan_frame(
                image_path, labels_dir, tags_by_stem.get(image_path.stem, {}), missing_labels, expected_hw, issues
            )
            if record is not None:
                records[record.stem] = record
        self.records: dict[str, FrameRecord] = records
        self._issues = issues
        self._frames_found = len(image_paths)

    def _scan_frame(
        self,
        image_path: Path,
        labels_dir: Path,
        tags: Mapping[str, Any],
        missing_labels: str,
        expected_hw: tuple[int, int] | None,
        issues: list[DataIssue],
    ) -> FrameRecord | None:
        try:
            shape, dtype = _read_image_header(image_path)
        except (OSError, ValueError, EOFError) as exc:
            issues.append(DataIssue(str(image_path), "corrupt_image", f"cannot read: {exc}; frame skipped"))
            return None
        if len(shape) != 3 or shape[2] != NUM_CHANNELS or shape[0] < 1 or shape[1] < 1:
            issues.append(
                DataIssue(str(image_path), "bad_image_shape", f"shape {shape}, expected (H, W, 5); frame skipped")
            )
            return None
        if expected_hw is not None and tuple(shape[:2]) != tuple(expected_hw):
            issues.append(
                DataIssue(
                    str(image_path), "bad_image_shape", f"size {shape[:2]}, expected {expected_hw}; frame skipped"
                )
            )
            return None
        if dtype != np.uint8:
            issues.append(
                DataIssue(str(image_path), "bad_image_dtype", f"dtype {dtype}, expected uint8; frame skipped")
            )
            return None
        height, width = int(shape[0]), int(shape[1])
        label_path = labels_dir / f"{image_path.stem}.txt"
        if not label_path.exists():
            issues.append(
                DataIssue(
                    str(label_path),
                    "missing_label_file",
                    "frame skipped" if missing_labels == "skip" else "frame kept without boxes",
                )
            )
            if missing_labels == "skip":
                return None
            text = ""
        else:
            try:
                text = label_path.read_text(encoding="utf-8")
            except (OSError, UnicodeDecodeError) as exc:
                issues.append(DataIssue(str(label_path), "unreadable_label_file", f"{exc}; frame skipped"))
                return None
        boxes, labels, line_issues = parse_yolo_labels(
            text, width_px=width, height_px=height, num_classes=self.num_classes, source=str(label_path)
        )
        issues.extend(line_issues)
        if label_path.exists() and len(labels) == 0:
            issues.append(DataIssue(str(label_path), "empty_labels", "no usable boxes; frame kept as a negative"))
        return FrameRecord(image_path.stem, image_path, height, width, boxes, labels, dict(tags))

    @property
    def stems(self) -> list[str]:
        """Usable frames in sequence order."""
        return list(self.records)

    def report(self, extra: Iterable[DataIssue] = ()) -> DatasetReport:
        issues = (*self._issues, *extra)
        return DatasetReport(
            root=str(self.root),
            frames_found=self._frames_found,
            frames_usable=len(self.records),
            boxes_usable=sum(len(r.labels) for r in self.records.values()),
            issues=tuple(issues),
        )

    def split_file_stems(self) -> dict[str, list[str]] | None:
        """Splits from ``train.txt``/``val.txt``/``test.txt`` if any exists, else None.

        Lines may be stems (``frame_00001``) or paths (``images/frame_00001.npy``, absolute);
        entries naming unusable frames are reported and left out.
        """
        files = {name: self.root / f"{name}.txt" for name in SPLIT_NAMES}
        if not any(p.exists() for p in files.values()):
            return None
        splits: dict[str, list[str]] = {}
        for name, path in files.items():
            stems: list[str] = []
            if path.exists():
                for line in path.read_text(encoding="utf-8").splitlines():
                    entry = line.strip()
                    if not entry or entry.startswith("#"):
                        continue
                    stem = Path(entry).stem
                    if stem in self.records:
                        stems.append(stem)
                    else:
                        self._issues.append(
                            DataIssue(str(path), "unknown_split_entry", f"{entry!r} is not a usable frame")
                        )
            splits[name] = stems
        return splits


# --------------------------------------------------------------------------------------------
# Splits

SplitMode = Literal["auto", "files", "random", "sequence"]


@dataclass(frozen=True)
class SplitSpec:
    """How to split frames.

    ``mode``: ``"files"`` uses the split files; ``"random"`` is the published code's per-frame
    shuffle (adjacent, nearly identical frames leak across splits); ``"sequence"`` assigns
    contiguous blocks (a manifest ``sequence`` tag, else ``block_len`` consecutive frames) and
    drops ``guard_frames`` at every block edge that borders another split; ``"auto"`` uses the
    split files when present, else ``"sequence"``.
    """

    mode: SplitMode = "auto"
    fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
    block_len: int = 50
    guard_frames: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mode not in ("auto", "files", "random", "sequence"):
            raise ValueError(f"split mode {self.mode!r}; allowed auto, files, random, sequence")
        if len(self.fractions) != 3 or any(f < 0 for f in self.fractions) or sum(self.fractions) <= 0:
            raise ValueError(f"split fractions {self.fractions}; need three non-negative numbers, sum > 0")
        if self.block_len < 1:
            raise ValueError(f"block_len={self.block_len}; must be >= 1")
        if self.guard_frames < 0:
            raise ValueError(f"guard_frames={self.guard_frames}; must be >= 0")


def _allocate(n_units: int, sizes: Sequence[int], fractions: Sequence[float]) -> list[int]:
    """Split index per unit (units already shuffled), filling splits by frame fraction."""
    total = sum(sizes)
    shares = np.asarray(fractions, dtype=float) / float(sum(fractions))
    targets = shares * total
    filled = np.zeros(3)
    out: list[int] = []
    for i in range(n_units):
        deficit = targets - filled
        k = int(np.argmax(deficit))
        out.append(k)
        filled[k] += sizes[i]
    return out


def split_frames(
    stems: Sequence[str],
    spec: SplitSpec,
    *,
    sequence_of: Mapping[str, Any] | None = None,
) -> dict[str, list[str]]:
    """Split ``stems`` (in sequence order) into train/val/test per ``spec`` (random/sequence).

    ``sequence_of`` maps a stem to its recording sequence id (from the manifest); when given
    for every stem, whole sequences are the units of the sequence split.
    """
    rng = np.random.default_rng(spec.seed)
    ordered = sorted(stems, key=_sort_key)
    if spec.mode == "random":
        perm = rng.permutation(len(ordered))
        which = _allocate(len(ordered), [1] * len(ordered), spec.fractions)
        assign = {ordered[int(p)]: which[i] for i, p in enumerate(perm)}
        return {name: [s for s in ordered if assign[s] == k] for k, name in enumerate(SPLIT_NAMES)}
    if spec.mode != "sequence":
        raise ValueError(f"split_frames handles modes 'random' and 'sequence', not {spec.mode!r}")
    if sequence_of is not None and all(s in sequence_of for s in ordered):
        unit_ids: list[Any] = []
        units: list[list[str]] = []
        for s in ordered:
            if not unit_ids or sequence_of[s] != unit_ids[-1]:
                unit_ids.append(sequence_of[s])
                units.append([])
            units[-1].append(s)
    else:
        units = [ordered[i : i + spec.block_len] for i in range(0, len(ordered), spec.block_len)]
    perm = rng.permutation(len(units))
    which = _allocate(len(units), [len(units[int(p)]) for p in perm], spec.fractions)
    unit_split = [0] * len(units)
    for i, p in enumerate(perm):
        unit_split[int(p)] = which[i]
    out: dict[str, list[str]] = {name: [] for name in SPLIT_NAMES}
    g = spec.guard_frames
    for u, frames in enumerate(units):
        lo, hi = 0, len(frames)
        if g and u > 0 and unit_split[u - 1] != unit_split[u]:
            lo = g
        if g and u + 1 < len(units) and unit_split[u + 1] != unit_split[u]:
            hi = len(frames) - g
        out[SPLIT_NAMES[unit_split[u]]].extend(frames[lo:hi])
    return out


def resolve_splits(index: DatasetIndex, spec: SplitSpec) -> dict[str, list[str]]:
    """Train/val/test stems for ``index``: split files (mode files/auto) or computed splits."""
    if spec.mode in ("files", "auto"):
        from_files = index.split_file_stems()
        if from_files is not None:
            return from_files
        if spec.mode == "files":
            raise FileNotFoundError(f"{index.root}: split mode 'files' but no train.txt/val.txt/test.txt")
        spec = SplitSpec("sequence", spec.fractions, spec.block_len, spec.guard_frames, spec.seed)
    sequence_of = {s: r.tags.get("sequence", r.tags.get("sequence_id")) for s, r in index.records.items()}
    has_sequences = all(v is not None for v in sequence_of.values())
    return split_frames(index.stems, spec, sequence_of=sequence_of if has_sequences else None)


# --------------------------------------------------------------------------------------------
# Normalization

NormalizationMode = Literal["paper", "published_code"]


@dataclass(frozen=True)
class ChannelStats:
    """Per-channel mean and std for 5-channel input scaled to [0, 1] (RGB, thermal, event)."""

    mean5: tuple[float, float, float, float, float]
    std5: tuple[float, float, float, float, float]
    mode: str = "paper"
    frames_used: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"mean5": list(self.mean5), "std5": list(self.std5), "mode": self.mode, "frames_used": self.frames_used}


def compute_channel_stats(
    index: DatasetIndex,
    stems: Sequence[str],
    *,
    mode: NormalizationMode = "paper",
    max_frames: int = 500,
    seed: int = 0,
) -> ChannelStats:
    """Normalization for the model, from the training split only.

    ``"paper"``: ImageNet mean/std for RGB; thermal and event mean/std measured on up to
    ``max_frames`` training frames (values in [0, 1]). ``"published_code"``: the authors' code
    applied mean 0.5, std 0.5 to raw 0-255 thermal/event values, i.e. 0.5/255 on [0, 1].
    """
    if mode == "published_code":
        half = 0.5 / 255.0
        return ChannelStats((*IMAGENET_MEAN_RGB, half, half), (*IMAGENET_STD_RGB, half, half), mode, 0)
    if mode != "paper":
        raise ValueError(f"normalization mode {mode!r}; allowed 'paper' or 'published_code'")
    if not stems:
        raise ValueError("compute_channel_stats: the training split is empty")
    rng = np.random.default_rng(seed)
    chosen = list(stems) if len(stems) <= max_frames else list(rng.choice(list(stems), max_frames, replace=False))
    total = np.zeros(2)
    total_sq = np.zeros(2)
    count = 0
    used = 0
    for stem in chosen:
        try:
            image = load_image(index.records[stem].image_path)
        except (OSError, ValueError, EOFError) as exc:
            log.warning("channel stats: skipping %s: %s", stem, exc)
            continue
        te = image[:, :, 3:5].reshape(-1, 2).astype(np.float64) / 255.0
        total += te.sum(axis=0)
        total_sq += np.square(te).sum(axis=0)
        count += te.shape[0]
        used += 1
    if count == 0:
        raise ValueError("compute_channel_stats: no training frame could be read")
    mean = total / count
    std = np.sqrt(np.maximum(total_sq / count - mean**2, 0.0))
    std = np.maximum(std, 1e-3)  # a constant channel (e.g. a dead sensor) must not divide by 0
    return ChannelStats(
        (*IMAGENET_MEAN_RGB, float(mean[0]), float(mean[1])),
        (*IMAGENET_STD_RGB, float(std[0]), float(std[1])),
        mode,
        used,
    )


# --------------------------------------------------------------------------------------------
# torch Dataset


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
