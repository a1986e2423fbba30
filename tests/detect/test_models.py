"""The detector builder: parameter counts, forward/backward, contracts, modality masking."""

from __future__ import annotations

import inspect

import pytest
import torch

from payload_app.detect import ModelConfig, ModelConfigError, build_detector
from payload_app.detect.mit import build_mit, count_parameters
from payload_app.types import Modality
from tests.detect.test_models_support import one_box_targets, random_images, tiny_detector


def _meta_count(**kwargs: object) -> int:
    with torch.device("meta"):
        return count_parameters(build_detector(**kwargs))  # type: ignore[arg-type]


@pytest.mark.parametrize(("in_chans", "expected"), [(3, 13_151_424), (2, 13_148_288)])
def test_mit_b1_encoder_parameter_count(in_chans: int, expected: int) -> None:
    with torch.device("meta"):
        assert count_parameters(build_mit("mit_b1", in_chans=in_chans)) == expected


@pytest.mark.parametrize(
    ("backbone", "expected"), [("mit_b0", 27_786_433), ("mit_b1", 60_014_945), ("mit_b2", 82_100_000)]
)
def test_reference_detector_parameter_counts_match_paper(backbone: str, expected: int) -> None:
    count = _meta_count(backbone=backbone)
    assert abs(count - expected) / expected < 1e-3, count


def test_mit_stage_strides_and_widths() -> None:
    enc = build_mit("mit_tiny", in_chans=2)
    feats = enc(torch.rand(1, 2, 64, 96))
    assert [tuple(f.shape) for f in feats] == [(1, 16, 16, 24), (1, 32, 8, 12), (1, 64, 4, 6), (1, 128, 2, 3)]


def test_builder_defaults_match_config_defaults() -> None:
    params = inspect.signature(build_detector).parameters
    defaults = ModelConfig().to_dict()
    for name, param in params.items():
        value = param.default
        value = list(value) if isinstance(value, tuple) else value
        assert defaults[name] == (value if value is not None else {}), name


@pytest.mark.parametrize("form", ["reference", "paper"])
@pytest.mark.parametrize("streams", ["dual", "triple"])
def test_train_step_and_eval_outputs(form: str, streams: str) -> None:
    model = tiny_detector(form=form, streams=streams)
    model.train()
    losses = model(random_images(2), one_box_targets(2))
    assert set(losses) == {"loss_classifier", "loss_box_reg", "loss_objectness", "loss_rpn_box_reg"}
    sum(losses.values()).backward()
    grads = [p.grad for p in model.backbone.body.encoders[1].parameters() if p.requires_grad]
    assert any(g is not None and g.abs().sum() > 0 for g in grads)
    model.eval()
    with torch.inference_mode():
        (out,) = model(random_images(1, 70, 90))
    assert out["boxes"].shape[1] == 4 and out["boxes"].shape[0] == out["scores"].shape[0] <= 20
    assert bool((out["boxes"][:, 2] <= 90).all()) and bool((out["boxes"][:, 3] <= 70).all())


def test_native_transform_pads_without_resizing() -> None:
    model = tiny_detector().eval()
    image_list, _ = model.transform(random_images(1, 301, 391))
    assert tuple(image_list.tensors.shape[-2:]) == (320, 416)
    assert image_list.image_sizes == [(301, 391)]


def test_torchvision800_transform_resizes() -> None:
    model = tiny_detector(resize="torchvision800").eval()
    image_list, _ = model.transform(random_images(1, 301, 391))
    assert image_list.image_sizes[0][0] == 800


def _boxes(model: torch.nn.Module, images: list[torch.Tensor], **kw: object) -> torch.Tensor:
    with torch.inference_mode():
        out = model(images, **kw)
    return torch.cat([out[0]["boxes"], out[0]["scores"][:, None]], dim=1)


@pytest.mark.parametrize(
    ("modalities", "absent"),
    [(("rgb", "thermal"), [4]), (("thermal", "event"), [0, 1, 2]), (("rgb",), [3, 4]),
     (("thermal",), [0, 1, 2, 4]), (("event",), [0, 1, 2, 3])],
)
def test_configured_modalities_remove_absent_channels(modalities: tuple[str, ...], absent: list[int]) -> None:
    model = tiny_detector(modalities=modalities).eval()
    images = random_images(1)
    changed = [images[0].clone()]
    changed[0][absent] = torch.rand(len(absent), *images[0].shape[1:])
    assert torch.equal(_boxes(model, images), _boxes(model, changed))


@pytest.mark.parametrize(("modality", "in_channels"), [("rgb", 3), ("thermal", 1), ("event", 1)])
def test_a_single_modality_model_has_one_stream_on_its_channels(modality: str, in_channels: int) -> None:
    model = tiny_detector(modalities=(modality,))
    body = model.backbone.body
    assert len(body.encoders) == 1 and len(body.fusions) == 0
    assert body.encoder(0).in_chans == in_channels


def test_runtime_modality_mask_removes_a_failed_sensor() -> None:
    model = tiny_detector().eval()
    images = random_images(1)
    changed = [images[0].clone()]
    changed[0][3] = 1.0 - changed[0][3]
    mask = Modality.RGB | Modality.EVENT
    assert torch.equal(_boxes(model, images, modality_mask=mask), _boxes(model, changed, modality_mask=mask))
    assert not torch.equal(_boxes(model, images), _boxes(model, changed))


def test_set_normalization_is_stored_in_state_dict() -> None:
    model = tiny_detector()
    model.set_normalization([0.4, 0.4, 0.4, 0.3, 0.1], [0.2, 0.2, 0.2, 0.1, 0.3])
    state = model.state_dict()
    assert torch.allclose(state["transform.channel_mean"], torch.tensor([0.4, 0.4, 0.4, 0.3, 0.1]))
    with pytest.raises(ValueError, match="5 means"):
        model.set_normalization([0.5] * 3, [0.5] * 3)
    with pytest.raises(ValueError, match="> 0"):
        model.set_normalization([0.5] * 5, [0.5, 0.5, 0.0, 0.5, 0.5])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"backbone": "resnet50"}, "unknown backbone 'resnet50'"),
        ({"fusion": "concat"}, "unknown fusion 'concat'"),
        ({"stages": (0, 5)}, "subset of"),
        ({"form": "mine"}, "form"),
        ({"modalities": ("lidar",)}, "allowed subsets"),
        ({"num_classes": 1}, "num_classes"),
    ],
)
def test_bad_builder_arguments_are_named(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ModelConfigError, match=match):
        tiny_detector(**kwargs)


def test_bad_inputs_give_clear_errors() -> None:
    model = tiny_detector().eval()
    with pytest.raises(ValueError, match=r"\(5, H, W\)"):
        model([torch.rand(3, 64, 64)])
    with pytest.raises(ValueError, match="float"):
        model([torch.zeros(5, 64, 64, dtype=torch.uint8)])
    with pytest.raises(TypeError, match="list"):
        model(torch.rand(1, 5, 64, 64))
    model.train()
    with pytest.raises(ValueError, match="target"):
        model(random_images(1))
    with pytest.raises(ValueError, match="degenerate"):
        model(random_images(1), [{"boxes": torch.tensor([[5.0, 5.0, 5.0, 9.0]]), "labels": torch.tensor([1])}])
