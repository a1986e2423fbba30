"""Preview mosaic of a dataset in the paper's layout: RGB, thermal and event per frame, boxes drawn.

Reads ``images/*.npy`` and ``labels/*.txt`` directly (any dataset in the layout, not only
synthetic ones), plus the time-of-day tag from ``manifest.json`` when present.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

BOX_BGR = (0, 255, 255)


def _labels_xyxy(path: Path, width: int, height: int) -> list[tuple[int, int, int, int]]:
    boxes: list[tuple[int, int, int, int]] = []
    if not path.exists():
        return boxes
    for line in path.read_text(encoding="utf-8").splitlines():
        parts = line.split()
        if len(parts) != 5:
            continue
        try:
            xc, yc, w, h = (float(p) for p in parts[1:])
        except ValueError:
            continue
        boxes.append((round((xc - w / 2) * width), round((yc - h / 2) * height),
                      round((xc + w / 2) * width) - 1, round((yc + h / 2) * height) - 1))
    return boxes


def _tags(root: Path) -> dict[str, str]:
    try:
        doc = json.loads((root / "manifest.json").read_text(encoding="utf-8"))
        return {f["stem"]: str(f.get("time_of_day", "")) for f in doc.get("frames", []) if "stem" in f}
    except (OSError, ValueError, AttributeError, TypeError):
        return {}


def preview_mosaic(root: str | Path, max_frames: int = 8) -> np.ndarray:
    """BGR mosaic (rows of RGB | thermal | event, boxes drawn) of up to ``max_frames`` frames
    spread evenly over the dataset. Raises ValueError when ``root`` has no images."""
    base = Path(root)
    images = sorted((base / "images").glob("*.npy"))
    if not images:
        raise ValueError(f"{base}: no images/*.npy found; is this a dataset directory?")
    if max_frames < 1:
        raise ValueError(f"max_frames = {max_frames}: must be >= 1")
    pick = np.unique(np.linspace(0, len(images) - 1, min(max_frames, len(images))).round().astype(int))
    tags = _tags(base)
    rows = []
    for i in pick:
        path = images[int(i)]
        arr = np.load(path)
        if arr.ndim != 3 or arr.shape[2] != 5 or arr.dtype != np.uint8:
            raise ValueError(f"{path}: expected (H, W, 5) uint8, got {arr.shape} {arr.dtype}")
        h, w = arr.shape[:2]
        tiles = [
            cv2.cvtColor(arr[..., :3], cv2.COLOR_RGB2BGR),
            cv2.applyColorMap(arr[..., 3], cv2.COLORMAP_INFERNO),
            cv2.cvtColor(arr[..., 4], cv2.COLOR_GRAY2BGR),
        ]
        boxes = _labels_xyxy(base / "labels" / f"{path.stem}.txt", w, h)
        for tile in tiles:
            for x0, y0, x1, y1 in boxes:
                cv2.rectangle(tile, (x0, y0), (x1, y1), BOX_BGR, 1)
        label = f"{path.stem} {tags.get(path.stem, '')} {len(boxes)} boxes"
        cv2.putText(tiles[0], label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(np.hstack(tiles))
    return np.vstack(rows)


def write_preview(root: str | Path, out_png: str | Path, max_frames: int = 8) -> Path:
    """Write :func:`preview_mosaic` as a PNG; returns the path."""
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), preview_mosaic(root, max_frames)):
        raise OSError(f"could not write {out}")
    return out
