"""A tiny tri-modal dataset in the paper's layout, written to real files for the detector tests.

Vehicles are rectangles that are hot in thermal, slightly brighter in RGB and outlined in the
event channel; they drift a few pixels per frame, so adjacent frames are nearly identical
(what makes a random per-frame split leak).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from payload_app.detect.data import DatasetIndex


def make_toy_dataset(
    root: Path,
    *,
    n_frames: int = 12,
    height: int = 64,
    width: int = 80,
    boxes_per_frame: int = 2,
    seed: int = 0,
    night_every: int = 2,
    split_files: bool = False,
) -> Path:
    """Write ``n_frames`` frames (H, W, 5) uint8 + YOLO labels + manifest under ``root``."""
    rng = np.random.default_rng(seed)
    (root / "images").mkdir(parents=True, exist_ok=True)
    (root / "labels").mkdir(parents=True, exist_ok=True)
    starts = rng.uniform([4, 4], [width - 28, height - 24], size=(boxes_per_frame, 2))
    sizes = rng.uniform([12, 10], [22, 18], size=(boxes_per_frame, 2))
    vel = rng.uniform(-1.5, 1.5, size=(boxes_per_frame, 2))
    manifest = []
    for f in range(n_frames):
        night = night_every > 0 and f % night_every == 1
        img = np.zeros((height, width, 5), dtype=np.uint8)
        base = 40 if night else 110
        img[:, :, :3] = rng.integers(base - 20, base + 20, size=(height, width, 3), dtype=np.uint8)
        img[:, :, 3] = rng.integers(20, 50, size=(height, width), dtype=np.uint8)
        img[:, :, 4] = rng.integers(0, 8, size=(height, width), dtype=np.uint8)
        lines = []
        for b in range(boxes_per_frame):
            x0, y0 = starts[b] + vel[b] * f
            x0 = float(np.clip(x0, 0, width - sizes[b, 0] - 1))
            y0 = float(np.clip(y0, 0, height - sizes[b, 1] - 1))
            w, h = sizes[b]
            xi0, yi0, xi1, yi1 = round(x0), round(y0), round(x0 + w), round(y0 + h)
            img[yi0:yi1, xi0:xi1, 3] = 230
            img[yi0:yi1, xi0:xi1, :3] = np.minimum(img[yi0:yi1, xi0:xi1, :3].astype(int) + 60, 255)
            img[yi0:yi1, [xi0, xi1 - 1], 4] = 255
            img[[yi0, yi1 - 1], xi0:xi1, 4] = 255
            xc, yc = (xi0 + xi1) / 2 / width, (yi0 + yi1) / 2 / height
            lines.append(f"0 {xc:.6f} {yc:.6f} {(xi1 - xi0) / width:.6f} {(yi1 - yi0) / height:.6f}")
        stem = f"frame_{f:05d}"
        np.save(root / "images" / f"{stem}.npy", img)
        (root / "labels" / f"{stem}.txt").write_text("\n".join(lines) + "\n")
        manifest.append({"stem": stem, "tags": {"time_of_day": "night" if night else "day"}})
    (root / "manifest.json").write_text(json.dumps({"frames": manifest}))
    if split_files:
        stems = [f"frame_{f:05d}" for f in range(n_frames)]
        n_val = max(1, n_frames // 4)
        (root / "train.txt").write_text("\n".join(stems[:-n_val]) + "\n")
        (root / "val.txt").write_text("\n".join(f"images/{s}.npy" for s in stems[-n_val:]) + "\n")
    return root


def test_toy_dataset_reads_clean(tmp_path: Path) -> None:
    root = make_toy_dataset(tmp_path / "ds", n_frames=6)
    index = DatasetIndex(root)
    report = index.report()
    assert report.frames_usable == 6
    assert report.boxes_usable == 12
    assert report.issues == ()
    conditions = [index.records[s].condition for s in index.stems]
    assert conditions == ["day", "night"] * 3
