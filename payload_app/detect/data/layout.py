"""The dataset layout's constants: channels, split names, box limits, conditions."""

from __future__ import annotations

from typing import Literal

NUM_CHANNELS = 5
SPLIT_NAMES: tuple[str, ...] = ("train", "val", "test")
IMAGENET_MEAN_RGB: tuple[float, float, float] = (0.485, 0.456, 0.406)
IMAGENET_STD_RGB: tuple[float, float, float] = (0.229, 0.224, 0.225)
MIN_BOX_SIDE_PX = 1.0
CLIP_REPORT_PX = 0.5
"""Boxes sticking out by less than this (rounding of normalized labels) are clipped silently."""

Condition = Literal["day", "night"]
