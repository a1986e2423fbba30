"""Training augmentation for 5-channel detection samples, seeded per sample.

Every transform maps ``(image (5, H, W) float [0, 1], boxes (N, 4) xyxy px, labels (N,),
rng: numpy Generator) -> (image, boxes, labels)``; random parameters come only from ``rng``
(the dataset seeds it from ``(seed, epoch, index)``), so runs are reproducible with any
number of loader workers. Geometry uses ``torchvision.transforms.v2.functional`` on the
image and its :class:`~torchvision.tv_tensors.BoundingBoxes` together, so boxes stay
consistent with pixels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torchvision import tv_tensors
from torchvision.transforms.v2 import functional as F

# Channel groups of the 5-channel frame (see payload_app.types).
MODALITY_CHANNELS: dict[str, tuple[int, ...]] = {"rgb": (0, 1, 2), "thermal": (3,), "event": (4,)}

Sample = tuple[torch.Tensor, torch.Tensor, torch.Tensor]


def _boxes(boxes: torch.Tensor, hw: tuple[int, int]) -> tv_tensors.BoundingBoxes:
    return tv_tensors.BoundingBoxes(boxes.reshape(-1, 4), format="XYXY", canvas_size=hw)


def _clip_and_filter(
    boxes: torch.Tensor, labels: torch.Tensor, hw: tuple[int, int], min_side_px: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Clip xyxy boxes to the (H, W) canvas; drop boxes with a side under ``min_side_px``."""
    h, w = hw
    boxes = boxes.clone()
    boxes[:, 0::2] = boxes[:, 0::2].clamp(0, w)
    boxes[:, 1::2] = boxes[:, 1::2].clamp(0, h)
    keep = ((boxes[:, 2] - boxes[:, 0]) >= min_side_px) & ((boxes[:, 3] - boxes[:, 1]) >= min_side_px)
    return boxes[keep], labels[keep]


@dataclass(frozen=True)
class Resize:
    """Deterministic resize to ``size_hw`` (pixels, H, W); boxes scaled with the image."""

    size_hw: tuple[int, int]

    def __post_init__(self) -> None:
        if len(self.size_hw) != 2 or min(self.size_hw) < 16:
            raise ValueError(f"input size {self.size_hw}; need (H, W) with both >= 16 px")

    def __call__(
        self, image: torch.Tensor, boxes: torch.Tensor, labels: torch.Tensor, rng: np.random.Generator
    ) -> Sample:
        size = [int(self.size_hw[0]), int(self.size_hw[1])]
        if list(image.shape[-2:]) == size:
            return image, boxes, labels
        hw = (int(image.shape[-2]), int(image.shape[-1]))
        out_boxes = F.resize(_boxes(boxes, hw), size)
        return F.resize(image, size, antialias=True), out_boxes.as_subclass(torch.Tensor), labels


@dataclass(frozen=True)
class HorizontalFlip:
    """Mirror left-right with probability ``p``."""

    p: float = 0.5

    def __call__(
        self, image: torch.Tensor, boxes: torch.Tensor, labels: torch.Tensor, rng: np.random.Generator
    ) -> Sample:
        if rng.random() >= self.p:
            return image, boxes, labels
        hw = (int(image.shape[-2]), int(image.shape[-1]))
        return F.horizontal_flip(image), F.horizontal_flip(_boxes(boxes, hw)).as_subclass(torch.Tensor), labels


@dataclass(frozen=True)
class ScaleJitter:
    """Resize by a factor drawn uniformly from ``[low, high]`` (small: e.g. 0.9-1.1)."""

    low: float = 0.9
    high: float = 1.1
    min_box_side_px: float = 1.0

    def __post_init__(self) -> None:
        if not 0 < self.low <= self.high:
            raise ValueError(f"scale jitter range [{self.low}, {self.high}]; need 0 < low <= high")

    def __call__(
        self, image: torch.Tensor, boxes: torch.Tensor, labels: torch.Tensor, rng: np.random.Generator
    ) -> Sample:
        factor = float(rng.uniform(self.low, self.high))
        h, w = int(image.shape[-2]), int(image.shape[-1])
        size = [max(16, round(h * factor)), max(16, round(w * factor))]
        out_image = F.resize(image, size, antialias=True)
        out_boxes = F.resize(_boxes(boxes, (h, w)), size).as_subclass(torch.Tensor)
        out_boxes, labels = _clip_and_filter(out_boxes, labels, (size[0], size[1]), self.min_box_side_px)
        return out_image, out_boxes, labels


@dataclass(frozen=True)
class RandomCrop:
    """A random ``size_hw`` window at the native scale (objects keep their pixel size).

    Training on crops costs a fraction of full frames per step while the detector still sees
    vehicles at the size it will meet in flight; evaluation and inference use whole frames.
    Boxes are clipped to the window; those keeping less than ``min_visible`` of their area (or a
    side under ``min_box_side_px``) are dropped. Frames smaller than the window pass unchanged.
    """

    size_hw: tuple[int, int]
    min_visible: float = 0.5
    min_box_side_px: float = 2.0

    def __post_init__(self) -> None:
        if len(self.size_hw) != 2 or min(self.size_hw) < 32:
            raise ValueError(f"crop size {self.size_hw}; need (H, W) with both >= 32 px")

    def __call__(
        self, image: torch.Tensor, boxes: torch.Tensor, labels: torch.Tensor, rng: np.random.Generator
    ) -> Sample:
        h, w = int(image.shape[-2]), int(image.shape[-1])
        ch, cw = min(self.size_hw[0], h), min(self.size_hw[1], w)
        top, left = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
        shifted = boxes.reshape(-1, 4) - torch.tensor([left, top, left, top], dtype=boxes.dtype)
        keep = self._visible_fraction(shifted, (ch, cw)) >= self.min_visible
        out_boxes, out_labels = _clip_and_filter(shifted[keep], labels[keep], (ch, cw), self.min_box_side_px)
        return image[..., top:top + ch, left:left + cw], out_boxes, out_labels

    @staticmethod
    def _visible_fraction(boxes: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
        h, w = hw
        x0, y0 = boxes[:, 0].clamp(0, w), boxes[:, 1].clamp(0, h)
        x1, y1 = boxes[:, 2].clamp(0, w), boxes[:, 3].clamp(0, h)
        inside = (x1 - x0).clamp(min=0) * (y1 - y0).clamp(min=0)
        full = ((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])).clamp(min=1e-6)
        return inside / full


@dataclass(frozen=True)
class RgbPhotometric:
    """Brightness/contrast/saturation/hue jitter on the RGB channels only (0-2).

    Thermal and event channels carry physical meaning (temperature, event counts) and are
    left untouched. Each factor is drawn from ``[1 - x, 1 + x]``; hue from ``[-hue, hue]``.
    """

    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.02
    p: float = 0.8

    def __call__(
        self, image: torch.Tensor, boxes: torch.Tensor, labels: torch.Tensor, rng: np.random.Generator
    ) -> Sample:
        if rng.random() >= self.p:
            return image, boxes, labels
        rgb = image[:3]
        rgb = F.adjust_brightness(rgb, float(rng.uniform(1 - self.brightness, 1 + self.brightness)))
        rgb = F.adjust_contrast(rgb, float(rng.uniform(1 - self.contrast, 1 + self.contrast)))
        rgb = F.adjust_saturation(rgb, float(rng.uniform(1 - self.saturation, 1 + self.saturation)))
        if self.hue > 0:
            rgb = F.adjust_hue(rgb, float(rng.uniform(-self.hue, self.hue)))
        return torch.cat([rgb.clamp(0, 1), image[3:]], dim=0), boxes, labels


@dataclass(frozen=True)
class ModalityDropout:
    """With probability ``p`` blank whole modalities (failed sensors), drawn among ``modalities``.

    A dropout blanks one modality; with probability ``keep_one_p`` it instead blanks all but
    one (a single surviving sensor, e.g. RGB only), so every input that ``eval --without``
    can produce is one the model has trained on. Blanked channels are set to ``fill5`` (per
    channel, [0, 1] units); pass the model's normalization mean so they are exactly 0 after
    normalization, as the model's own modality masking (``modality_mask`` /
    :func:`payload_app.detect.normalize.mask_absent`) does. Never blanks every modality.
    """

    p: float = 0.1
    modalities: tuple[str, ...] = ("rgb", "thermal", "event")
    fill5: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    keep_one_p: float = 0.0
    keep_mix: tuple[tuple[str, float], ...] = ()
    """Explicit mix instead of ``p``/``keep_one_p``: (kept modalities joined by ``+``, weight)
    pairs, e.g. ``(("rgb+thermal+event", 0.25), ("rgb+event", 0.25), ("rgb", 0.25), ...)``;
    each draw keeps one entry's modalities (weights are normalized) and blanks the others.
    Only the modalities in ``modalities`` count; an entry keeping none of them blanks nothing."""

    def __post_init__(self) -> None:
        unknown = [m for m in self.modalities if m not in MODALITY_CHANNELS]
        if unknown:
            raise ValueError(f"modality dropout: unknown modalities {unknown}; allowed {sorted(MODALITY_CHANNELS)}")
        if len(self.fill5) != 5:
            raise ValueError(f"modality dropout: fill5 needs 5 values (R, G, B, T, E), got {len(self.fill5)}")
        for name, value in (("p", self.p), ("keep_one_p", self.keep_one_p)):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"modality dropout: {name}={value}; must be in [0, 1]")
        for kept, weight in self.keep_mix:
            names = kept.split("+")
            bad = [m for m in names if m not in MODALITY_CHANNELS]
            if bad or len(set(names)) != len(names):
                raise ValueError(
                    f"modality dropout: keep_mix entry {kept!r}; expected modalities from "
                    f"{sorted(MODALITY_CHANNELS)} joined by '+'"
                )
            if not weight >= 0.0:
                raise ValueError(f"modality dropout: keep_mix weight {weight} for {kept!r}; must be >= 0")
        if self.keep_mix and sum(w for _, w in self.keep_mix) <= 0.0:
            raise ValueError("modality dropout: keep_mix weights sum to 0")

    def blanked(self, rng: np.random.Generator) -> tuple[str, ...]:
        """The modalities one draw blanks (empty: none); consumes ``rng`` identically per call."""
        n = len(self.modalities)
        if self.keep_mix:
            return self._blanked_by_mix(rng) if n >= 2 else ()
        if n < 2 or rng.random() >= self.p:
            return ()
        if n > 2 and rng.random() < self.keep_one_p:
            keep = self.modalities[int(rng.integers(n))]
            return tuple(m for m in self.modalities if m != keep)
        return (self.modalities[int(rng.integers(n))],)

    def _blanked_by_mix(self, rng: np.random.Generator) -> tuple[str, ...]:
        weights = np.array([w for _, w in self.keep_mix], dtype=np.float64)
        u = rng.random() * float(weights.sum())
        entry = min(int(np.searchsorted(np.cumsum(weights), u, side="right")), len(weights) - 1)
        kept = set(self.keep_mix[entry][0].split("+")) & set(self.modalities)
        if not kept:
            return ()
        return tuple(m for m in self.modalities if m not in kept)

    def __call__(
        self, image: torch.Tensor, boxes: torch.Tensor, labels: torch.Tensor, rng: np.random.Generator
    ) -> Sample:
        names = self.blanked(rng)
        if not names:
            return image, boxes, labels
        image = image.clone()
        for name in names:
            for c in MODALITY_CHANNELS[name]:
                image[c] = float(self.fill5[c])
        return image, boxes, labels


@dataclass(frozen=True)
class Compose:
    """Apply transforms in order with one generator."""

    transforms: tuple[object, ...]

    def __call__(
        self, image: torch.Tensor, boxes: torch.Tensor, labels: torch.Tensor, rng: np.random.Generator
    ) -> Sample:
        for t in self.transforms:
            image, boxes, labels = t(image, boxes, labels, rng)  # type: ignore[operator]
        return image, boxes, labels


@dataclass(frozen=True)
class AugmentConfig:
    """Which augmentations training uses (the published code used none: ``enabled=False``)."""

    enabled: bool = True
    hflip_p: float = 0.5
    scale_low: float = 0.9
    scale_high: float = 1.1
    photometric_p: float = 0.8
    modality_dropout_p: float = 0.3
    """Chance a training sample loses sensors (:class:`ModalityDropout`; 0: off)."""
    modality_dropout_keep_one_p: float = 0.4
    """Of those, the chance only one modality survives (else exactly one is lost)."""
    modality_keep_mix: tuple[tuple[str, float], ...] = ()
    """Explicit (kept modalities, weight) mix replacing the two above (``ModalityDropout.keep_mix``)."""
    crop_hw: tuple[int, int] | None = None
    """Train on random native-scale crops of this size (None: whole frames)."""

    def __post_init__(self) -> None:
        if self.modality_keep_mix:
            ModalityDropout(keep_mix=tuple(self.modality_keep_mix))  # raises ValueError naming the bad entry


def build_transform(
    *,
    train: bool,
    input_size_hw: tuple[int, int] | None = None,
    augment: AugmentConfig | None = None,
    modalities: Sequence[str] = ("rgb", "thermal", "event"),
    fill5: Sequence[float] | None = None,
) -> Compose:
    """The sample transform: optional fixed resize, then (training only) augmentation.

    Modality dropout only draws from ``modalities`` (the inputs the model actually uses) and
    fills with ``fill5`` (the normalization mean, so a blanked stream normalizes to 0).
    """
    steps: list[object] = []
    if input_size_hw is not None:
        steps.append(Resize(tuple(input_size_hw)))  # type: ignore[arg-type]
    aug = augment or AugmentConfig()
    if train and aug.enabled:
        if aug.crop_hw is not None:
            steps.append(RandomCrop(tuple(aug.crop_hw)))  # type: ignore[arg-type]
        if aug.scale_low != 1.0 or aug.scale_high != 1.0:
            steps.append(ScaleJitter(aug.scale_low, aug.scale_high))
        if aug.hflip_p > 0:
            steps.append(HorizontalFlip(aug.hflip_p))
        if aug.photometric_p > 0 and "rgb" in modalities:
            steps.append(RgbPhotometric(p=aug.photometric_p))
        if (aug.modality_dropout_p > 0 or aug.modality_keep_mix) and len(modalities) >= 2:
            fill = tuple(float(v) for v in fill5) if fill5 is not None else (0.0,) * 5
            steps.append(
                ModalityDropout(
                    aug.modality_dropout_p,
                    tuple(modalities),
                    fill,
                    aug.modality_dropout_keep_one_p,
                    tuple((str(k), float(w)) for k, w in aug.modality_keep_mix),
                )
            )
    return Compose(tuple(steps))
