"""Augmentation keeps boxes consistent with pixels, touches only RGB photometrically, is seeded."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from payload_app.detect.augment import (
    MODALITY_CHANNELS,
    AugmentConfig,
    HorizontalFlip,
    ModalityDropout,
    Resize,
    RgbPhotometric,
    ScaleJitter,
    build_transform,
)
from payload_app.detect.model import build_detector
from payload_app.detect.normalize import channel_keep, mask_absent
from payload_app.detect.presets import preset
from payload_app.types import Modality


def _scene(h: int = 48, w: int = 64) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    image = torch.zeros(5, h, w)
    boxes = torch.tensor([[5.0, 8.0, 21.0, 20.0], [40.0, 30.0, 60.0, 44.0]])
    for x0, y0, x1, y1 in boxes.int().tolist():
        image[3, y0:y1, x0:x1] = 1.0  # hot rectangle exactly under each box
    image[:3] = 0.5
    return image, boxes, torch.tensor([1, 1])


def _mass_inside(image: torch.Tensor, boxes: torch.Tensor) -> float:
    """Fraction of the thermal channel's mass inside the boxes (1.0 = boxes match pixels)."""
    inside = torch.zeros_like(image[3], dtype=torch.bool)
    for x0, y0, x1, y1 in boxes.round().int().tolist():
        inside[y0:y1, x0:x1] = True
    return float(image[3][inside].sum() / image[3].sum())


def test_flip_moves_boxes_with_pixels() -> None:
    image, boxes, labels = _scene()
    out, out_boxes, _ = HorizontalFlip(p=1.0)(image, boxes, labels, np.random.default_rng(0))
    assert out_boxes[0].tolist() == [64 - 21.0, 8.0, 64 - 5.0, 20.0]
    assert _mass_inside(out, out_boxes) == pytest.approx(1.0)


@pytest.mark.parametrize("seed", range(5))
def test_scale_jitter_and_resize_keep_boxes_on_the_objects(seed: int) -> None:
    image, boxes, labels = _scene()
    rng = np.random.default_rng(seed)
    out, out_boxes, out_labels = ScaleJitter(0.8, 1.25)(image, boxes, labels, rng)
    assert len(out_labels) == 2
    assert _mass_inside(out, out_boxes) > 0.9
    out, out_boxes, _ = Resize((96, 128))(image, boxes, labels, rng)
    assert out.shape[-2:] == (96, 128)
    assert out_boxes[0].tolist() == [10.0, 16.0, 42.0, 40.0]


def test_photometric_changes_rgb_only_and_modality_dropout_zeroes_one_stream() -> None:
    image, boxes, labels = _scene()
    out, _, _ = RgbPhotometric(p=1.0)(image, boxes, labels, np.random.default_rng(1))
    assert not torch.equal(out[:3], image[:3])
    assert torch.equal(out[3:], image[3:])
    zeroed = set()
    for seed in range(20):
        out, _, _ = ModalityDropout(p=1.0)(image, boxes, labels, np.random.default_rng(seed))
        zeroed.update(name for name, ch in {"rgb": [0, 1, 2], "thermal": [3]}.items() if out[ch].abs().sum() == 0)
    assert zeroed == {"rgb", "thermal"}
    with pytest.raises(ValueError, match="unknown modalities"):
        ModalityDropout(modalities=("rgb", "lidar"))


def test_pipeline_is_deterministic_for_a_seed() -> None:
    image, boxes, labels = _scene()
    transform = build_transform(train=True, augment=AugmentConfig(modality_dropout_p=0.5))
    a = transform(image, boxes, labels, np.random.default_rng([0, 1, 2]))
    b = transform(image, boxes, labels, np.random.default_rng([0, 1, 2]))
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    eval_transform = build_transform(train=False, input_size_hw=(48, 64))
    out = eval_transform(image, boxes, labels, np.random.default_rng(0))
    assert torch.equal(out[0], image) and torch.equal(out[1], boxes)


def test_bad_parameters_are_rejected() -> None:
    with pytest.raises(ValueError, match="scale jitter"):
        ScaleJitter(1.2, 0.8)
    with pytest.raises(ValueError, match="input size"):
        Resize((8, 8))


def test_random_crop_keeps_native_scale_and_drops_mostly_cut_boxes() -> None:
    from payload_app.detect.augment import RandomCrop

    image = torch.arange(5 * 301 * 391, dtype=torch.float32).reshape(5, 301, 391)
    boxes = torch.tensor([[100.0, 100.0, 120.0, 110.0], [0.0, 0.0, 390.0, 300.0]])
    labels = torch.tensor([1, 1])
    crop = RandomCrop((160, 208), min_visible=0.5)
    for seed in range(20):
        rng = np.random.default_rng(seed)
        out, out_boxes, out_labels = crop(image, boxes, labels, rng)
        assert out.shape == (5, 160, 208)
        top, left = int(out[0, 0, 0].item()) // 391, int(out[0, 0, 0].item()) % 391
        assert torch.equal(out, image[:, top:top + 160, left:left + 208])  # a window, not a resize
        # The frame-sized box keeps < 50 % of its area in any crop: always dropped.
        assert len(out_boxes) <= 1 and len(out_labels) == len(out_boxes)
        if len(out_boxes):
            w, h = out_boxes[0, 2] - out_boxes[0, 0], out_boxes[0, 3] - out_boxes[0, 1]
            assert w <= 20 and h <= 10 and w * h >= 0.5 * 200


def test_modality_dropout_blanks_one_or_keeps_one_never_all() -> None:
    image, boxes, labels = _scene()
    image[4] = 0.7
    drop = ModalityDropout(p=1.0, keep_one_p=0.5)
    seen = set()
    for seed in range(60):
        out, _, _ = drop(image, boxes, labels, np.random.default_rng(seed))
        blank = frozenset(name for name, ch in MODALITY_CHANNELS.items() if out[list(ch)].abs().sum() == 0)
        assert len(blank) in (1, 2)  # never all three
        seen.add(blank)
    singles = {frozenset({m}) for m in MODALITY_CHANNELS}
    pairs = {frozenset(MODALITY_CHANNELS) - {m} for m in MODALITY_CHANNELS}
    assert seen == singles | pairs
    assert not ModalityDropout(p=0.0, keep_one_p=1.0).blanked(np.random.default_rng(0))
    with pytest.raises(ValueError, match="keep_one_p"):
        ModalityDropout(keep_one_p=1.5)
    assert AugmentConfig().modality_dropout_p > 0 and AugmentConfig().modality_dropout_keep_one_p > 0


def test_training_dropout_is_exactly_the_input_eval_without_gives_the_model() -> None:
    """A sensor blanked by training augmentation is the same tensor the model's own
    ``modality_mask`` (``eval --without``) produces, so the detector output is identical."""
    torch.manual_seed(0)
    model = build_detector(**preset("test_tiny"))
    mean5 = (0.41, 0.43, 0.40, 0.52, 0.50)
    model.set_normalization(mean5, (0.2, 0.2, 0.2, 0.25, 0.1))
    model.eval()
    image = torch.rand(5, 64, 80)
    rng = np.random.default_rng(3)
    for without in (("thermal",), ("rgb", "event"), ("event",)):
        drop = ModalityDropout(p=1.0, fill5=mean5, keep_one_p=0.5)
        for _ in range(100):  # draw until this combination comes up
            state = rng.bit_generator.state
            if set(drop.blanked(rng)) == set(without):
                break
        else:
            raise AssertionError(f"{without} never drawn")
        rng.bit_generator.state = state
        blanked, _, _ = drop(image, torch.zeros(0, 4), torch.zeros(0, dtype=torch.int64), rng)
        mask = Modality.ALL & ~Modality.parse(list(without))
        keep = channel_keep(mask)
        assert torch.equal(mask_absent(image, keep, model.transform.channel_mean), blanked)
        with torch.no_grad():
            a = model([blanked])[0]
            b = model([image], modality_mask=mask)[0]
        assert all(torch.equal(a[k], b[k]) for k in ("boxes", "scores", "labels"))


def test_modality_keep_mix_draws_the_given_kept_subsets_at_their_weights() -> None:
    """An explicit mix (e.g. thermal lost in half the samples, RGB alone in a quarter) keeps
    exactly one entry's modalities per draw, at the entry's normalized weight."""
    mix = (("rgb+thermal+event", 0.25), ("rgb+event", 0.25), ("rgb", 0.25), ("thermal+event", 0.25))
    drop = ModalityDropout(fill5=(0.5,) * 5, keep_mix=mix)
    rng = np.random.default_rng(0)
    draws = [frozenset(drop.blanked(rng)) for _ in range(4000)]
    expected = {frozenset(): 0.25, frozenset({"thermal"}): 0.25, frozenset({"thermal", "event"}): 0.25,
                frozenset({"rgb"}): 0.25}
    assert set(draws) == set(expected)
    for blanked, share in expected.items():
        assert abs(draws.count(blanked) / len(draws) - share) < 0.03
    image, boxes, labels = _scene()
    out, _, _ = ModalityDropout(fill5=(0.5,) * 5, keep_mix=(("rgb", 1.0),))(image, boxes, labels, rng)
    assert torch.equal(out[:3], image[:3]) and bool((out[3:] == 0.5).all())
    # Only the model's modalities count: an RGB+thermal model never blanks both.
    two = ModalityDropout(modalities=("rgb", "thermal"), keep_mix=(("event", 1.0),))
    assert two.blanked(rng) == ()
    # The training config carries it, and bad entries fail with the entry named.
    transform = build_transform(train=True, augment=AugmentConfig(modality_dropout_p=0.0, modality_keep_mix=mix))
    assert any(isinstance(t, ModalityDropout) and t.keep_mix == mix for t in transform.transforms)
    for bad, match in ((("rgb+lidar", 1.0),), "rgb\\+lidar"), ((("rgb", -1.0),), "weight"), ((("rgb", 0.0),), "sum"):
        with pytest.raises(ValueError, match=match):
            AugmentConfig(modality_keep_mix=bad)


def test_modality_mix_flag_parses_and_reaches_the_train_config() -> None:
    import argparse

    from payload_app.detect.experiment_cli import parse_modality_mix
    from payload_app.detect.train import TrainConfig

    mix = parse_modality_mix("rgb+thermal+event=0.5, rgb=0.5")
    assert mix == (("rgb+thermal+event", 0.5), ("rgb", 0.5))
    cfg = TrainConfig.from_mapping({"data_dir": "d", "out_dir": "o", "augment": {"modality_keep_mix": mix}})
    assert TrainConfig.from_mapping(cfg.to_dict()).augment.modality_keep_mix == mix  # checkpoint round trip
    for text in ("rgb", "rgb=x", "rgb=-1", "=0.5"):
        with pytest.raises(argparse.ArgumentTypeError, match="KEPT=WEIGHT"):
            parse_modality_mix(text)
