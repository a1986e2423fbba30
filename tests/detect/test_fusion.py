"""Fusion operators: contract (stride and width preserved), gradients, equations, bad options."""

from __future__ import annotations

import math

import pytest
import torch

from payload_app.detect.backbone import MultiStreamBackbone
from payload_app.detect.fusion import FORMS, FUSIONS, build_fusion
from payload_app.detect.fusion.bite import BiTEPaper
from payload_app.detect.fusion.cssa import straight_through_keep
from payload_app.detect.fusion.mage import MAGE

OPERATORS = sorted(FUSIONS)


def test_registry_has_all_operators() -> None:
    assert set(OPERATORS) >= {"mage_bite", "mage", "bite", "cssa", "gaff"}


@pytest.mark.parametrize("name", OPERATORS)
@pytest.mark.parametrize("form", FORMS)
def test_operator_preserves_shape_and_trains(name: str, form: str) -> None:
    block = build_fusion(name, 16, num_heads=2, form=form)
    x_a = torch.randn(2, 16, 6, 7, requires_grad=True)
    x_b = torch.randn(2, 16, 6, 7, requires_grad=True)
    fused, next_a, next_b = block(x_a, x_b)
    assert fused.shape == next_a.shape == next_b.shape == x_a.shape
    (fused.square().mean() + next_a.mean() + next_b.mean()).backward()
    assert x_a.grad is not None and x_b.grad is not None
    no_grad = [n for n, p in block.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not no_grad, f"parameters without gradient: {no_grad}"


@pytest.mark.parametrize("name", OPERATORS)
@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("stage", [1, 2, 3, 4])
def test_operator_at_every_stage_in_backbone(name: str, form: str, stage: int) -> None:
    body = MultiStreamBackbone(backbone="mit_tiny", fusion=name, stages=(stage,), form=form, drop_path_rate=0.0)
    feats = body(torch.rand(1, 5, 64, 96))
    assert [tuple(f.shape[1:]) for f in feats.values()] == [(16, 16, 24), (32, 8, 12), (64, 4, 6), (128, 2, 3)]
    sum(f.mean() for f in feats.values()).backward()
    fusion_params = list(body.fusions[str(stage)].parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in fusion_params)


def test_reference_form_feeds_rectified_streams_paper_form_the_fused_map() -> None:
    x = torch.rand(1, 5, 64, 96)
    ref = MultiStreamBackbone(backbone="mit_tiny", stages=(1,), form="reference", drop_path_rate=0.0).eval()
    paper = MultiStreamBackbone(backbone="mit_tiny", stages=(1,), form="paper", drop_path_rate=0.0).eval()
    paper.load_state_dict(ref.state_dict(), strict=False)  # encoders are identical in both forms
    with torch.no_grad():
        s1_a = ref.encoder(0).stage(0, x[:, :3])
        s1_b = ref.encoder(1).stage(0, x[:, 3:])
        _, r_a, r_b = ref.fusions["1"](s1_a, s1_b)
        expected_ref = (ref.encoder(0).stage(1, r_a) + ref.encoder(1).stage(1, r_b)) / 2
        assert torch.allclose(ref(x)["1"], expected_ref, atol=1e-5)
        fused_p, _, _ = paper.fusions["1"](s1_a, s1_b)
        expected_paper = (paper.encoder(0).stage(1, fused_p) + paper.encoder(1).stage(1, fused_p)) / 2
        assert torch.allclose(paper(x)["1"], expected_paper, atol=1e-5)


@pytest.mark.parametrize("form", FORMS)
def test_mage_equations(form: str) -> None:
    mage = MAGE(8, form=form)
    x_a, x_b = torch.randn(1, 8, 5, 5), torch.randn(1, 8, 5, 5)
    z = torch.cat([x_a, x_b], 1)
    c_a, _ = mage.channel_gates(z)
    s_a, _ = mage.spatial_gates(z)
    out_a, _ = mage(x_a, x_b)
    expected = x_a + 0.5 * c_a * x_b + 0.5 * s_a * x_b if form == "reference" else x_a + s_a * (c_a * x_b)
    assert torch.allclose(out_a, expected, atol=1e-6)


def test_paper_bite_is_token_softmax_cross_attention() -> None:
    bite = BiTEPaper(8, num_heads=1).eval()
    x_a, x_b = torch.randn(1, 8, 3, 4), torch.randn(1, 8, 3, 4)
    t_a, t_b = x_a.flatten(2).transpose(1, 2), x_b.flatten(2).transpose(1, 2)
    attn = torch.softmax(bite.q_a(t_a) @ bite.k_b(t_b).transpose(1, 2) / math.sqrt(8), dim=-1)
    new_a = t_a + attn @ bite.v_b(t_b)
    attn_b = torch.softmax(bite.q_b(t_b) @ bite.k_a(t_a).transpose(1, 2) / math.sqrt(8), dim=-1)
    new_b = t_b + attn_b @ bite.v_a(t_a)
    z = torch.cat([new_a, new_b], -1).transpose(1, 2).reshape(1, 16, 3, 4)
    assert torch.allclose(bite(x_a, x_b), bite.pointwise(bite.depthwise(z)), atol=1e-5)


def test_cssa_switches_low_score_channels_with_straight_through_gradient() -> None:
    scores = torch.tensor([0.2, 0.8], requires_grad=True)
    keep = straight_through_keep(scores, 0.5)
    assert keep.tolist() == [0.0, 1.0]
    keep.sum().backward()
    assert scores.grad is not None and scores.grad.tolist() == [1.0, 1.0]


@pytest.mark.parametrize(
    "options", [{"se_ratio": 8}, {"guidance": "shared"}, {"merge": "bottleneck"}, {"se_ratio": 4, "merge": "direct"}]
)
def test_gaff_variants(options: dict[str, object]) -> None:
    block = build_fusion("gaff", 16, num_heads=1, form="reference", **options)
    fused, _, _ = block(torch.randn(1, 16, 4, 4), torch.randn(1, 16, 4, 4))
    assert fused.shape == (1, 16, 4, 4)


@pytest.mark.parametrize(
    ("name", "options", "match"),
    [
        ("cssa", {"tau": 1.5}, "tau must be in"),
        ("gaff", {"se_ratio": 3}, "se_ratio must be one of"),
        ("gaff", {"guidance": "mixed"}, "guidance must be one of"),
        ("gaff", {"merge": "sum"}, "merge must be one of"),
        ("mage_bite", {"colour": 1}, "bad options"),
        ("nope", {}, "unknown fusion 'nope'"),
    ],
)
def test_bad_fusion_options(name: str, options: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        build_fusion(name, 16, num_heads=1, form="reference", **options)


def test_heads_must_divide_width_and_inputs_must_match() -> None:
    with pytest.raises(ValueError, match="divide channels"):
        build_fusion("mage_bite", 10, num_heads=3, form="reference")
    block = build_fusion("mage_bite", 8, num_heads=1, form="reference")
    with pytest.raises(ValueError, match="equal shape"):
        block(torch.randn(1, 8, 4, 4), torch.randn(1, 8, 4, 5))
