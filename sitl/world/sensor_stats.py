"""Statistics of rendered frames: does each modality carry the vehicles? (issue 12 targets)

* thermal box contrast: ``(mean(box) - mean(frame)) / std(frame)`` of the 8-bit thermal image
  per labelled vehicle box; a frame "shows" its vehicles when the mean of ``|contrast|`` over
  its boxes reaches ``min_sigma`` (0.3 sigma, either sign);
* event rate: events per pixel per second of a rendered window.

Works on images (``box_contrasts``) or on a written dataset directory (``dataset_contrast_report``,
the JSON of ``payload-app dataset stats``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

THERMAL_CHANNEL = 3


def box_contrasts(image: np.ndarray, boxes_xyxy_px: Sequence[Sequence[float]]) -> list[float]:
    """Signed contrast of each box against the whole ``image`` (H, W), in frame standard deviations
    (boxes wholly outside the image left out)."""
    return [c for c in _box_contrasts_or_none(image, boxes_xyxy_px) if c is not None]


def _box_contrasts_or_none(image: np.ndarray, boxes_xyxy_px: Sequence[Sequence[float]]) -> list[float | None]:
    """:func:`box_contrasts` with None in the place of each box wholly outside the image."""
    img = np.asarray(image, np.float32)
    sigma = float(img.std())
    mean = float(img.mean())
    out: list[float | None] = []
    h, w = img.shape
    for x0, y0, x1, y1 in boxes_xyxy_px:
        c0, r0 = max(int(np.floor(x0)), 0), max(int(np.floor(y0)), 0)
        c1, r1 = min(int(np.ceil(x1)), w), min(int(np.ceil(y1)), h)
        out.append(None if c1 <= c0 or r1 <= r0 else (float(img[r0:r1, c0:c1].mean()) - mean) / max(sigma, 1e-6))
    return out


CHANNELS: dict[str, int] = {"red": 0, "green": 1, "blue": 2, "thermal": THERMAL_CHANNEL, "event": 4}
"""Channel names of the dataset's 5-channel frames (:mod:`sitl.world.dataset`)."""


def _shown(values: Sequence[float], min_sigma: float) -> dict[str, float | int | None]:
    """Count, fraction >= ``min_sigma`` and median of ``values`` (None when there are none)."""
    if not values:
        return {"n": 0, "shown_fraction": None, "median_sigma": None}
    arr = np.asarray(values, np.float64)
    return {"n": int(arr.size), "shown_fraction": round(float((arr >= min_sigma).mean()), 4),
            "median_sigma": round(float(np.median(arr)), 4)}


def dataset_contrast_report(data_dir: str | Path, channel: str = "thermal", min_sigma: float = 0.3
                            ) -> dict[str, Any]:
    """How well one channel of a written dataset shows its labelled vehicles.

    ``frames``: the frames with vehicles, each scored by the mean ``|contrast|`` of its boxes (the
    issue 12 target: >= 0.3 sigma in >= 70 % of them), overall and by condition (``day`` = day +
    dusk, ``night``; ``wet`` = rained on, ``dry``); ``boxes``: each box's ``|contrast|`` by moving or
    parked vehicle and day or night. Contrasts in frame standard deviations of that channel.
    Raises ``ValueError`` for an unknown channel or a directory without a readable manifest.
    """
    if channel not in CHANNELS:
        raise ValueError(f"channel {channel!r} is unknown; allowed: {', '.join(CHANNELS)}")
    root = Path(data_dir)
    try:
        entries = json.loads((root / "manifest.json").read_text(encoding="utf-8"))["frames"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{root}: no readable dataset manifest ({exc})") from exc
    frames: dict[str, list[float]] = {"all": [], "day": [], "night": [], "wet": [], "dry": []}
    boxes: dict[str, list[float]] = {f"{m}_{c}": [] for m in ("moving", "parked") for c in ("day", "night")}
    for entry in entries:
        vehicles = [v for v in entry["vehicles"] if v["labelled"]]
        if not vehicles:
            continue
        try:
            image = np.load(root / "images" / f"{entry['stem']}.npy", mmap_mode="r")[..., CHANNELS[channel]]
        except (OSError, ValueError) as exc:
            raise ValueError(f"{root}: frame {entry['stem']} unreadable ({exc})") from exc
        contrasts = [(v, abs(c)) for v, c in zip(vehicles, _box_contrasts_or_none(
            np.asarray(image), [v["box_xyxy_px"] for v in vehicles]), strict=True) if c is not None]
        if not contrasts:
            continue
        condition = "night" if entry["night"] else "day"
        weather = "wet" if entry.get("thermal_washout", 0.0) > 0 else "dry"  # datasets from before rain: dry
        for key in ("all", condition, weather):
            frames[key].append(float(np.mean([c for _, c in contrasts])))
        for v, c in contrasts:
            boxes[f"{'moving' if v['moving'] else 'parked'}_{condition}"].append(c)
    return {"dataset": str(root), "channel": channel, "min_sigma": min_sigma,
            "frames": {key: _shown(vals, min_sigma) for key, vals in frames.items()},
            "boxes": {key: _shown(vals, min_sigma) for key, vals in boxes.items()}}


def event_rate_hz_px(n_events: int, window_s: float, shape_hw: tuple[int, int]) -> float:
    """Mean events per pixel per second."""
    return n_events / max(window_s, 1e-9) / (shape_hw[0] * shape_hw[1])
