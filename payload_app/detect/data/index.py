"""The scanned dataset: :class:`DatasetIndex` (every frame validated once) and its manifest."""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np

from payload_app.detect.data.frames import FrameRecord, frame_sort_key, parse_yolo_labels, read_image_header
from payload_app.detect.data.layout import NUM_CHANNELS, SPLIT_NAMES
from payload_app.detect.data.report import DataIssue, DatasetReport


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
        image_paths = sorted(images_dir.glob("*.npy"), key=lambda p: frame_sort_key(p.stem))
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
            shape, dtype = read_image_header(image_path)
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
