"""BiTE: Bidirectional Token Exchange, merging two rectified streams into one map.

Two structures, chosen by ``form``:

* ``reference`` (the authors' code, CMX's feature-fusion module), :class:`BiTEReference`:
  per stream Linear(C, 2C) + ReLU split into a kept half and an exchanged half; the halves
  meet in *linear context attention* (per head a d x d context ``softmax(K^T V)`` of the other
  stream, applied to the stream's own tokens as queries, no query projection: cost linear in
  the number of tokens); concat -> Linear(2C, C) -> LayerNorm with a residual; then a channel
  embedding of the 2C concat: 1x1 2C -> C residual + (1x1 -> depthwise 3x3 -> ReLU -> 1x1 ->
  BN), followed by BN.
* ``paper`` (Sec. 3.3, BiTE equations), :class:`BiTEPaper`: token softmax cross-attention
  ``T_s + softmax(Q_s K_other^T / sqrt(d)) V_other`` with per-stream W_Q, W_K, W_V, computed
  with :func:`torch.nn.functional.scaled_dot_product_attention` (quadratic in tokens), concat
  -> depthwise 3x3 -> 1x1 2C -> C.

The ``bite`` fusion operator (BiTE-only ablation) feeds the raw streams to BiTE and passes
them on unchanged as the "rectified" streams.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from payload_app.detect.fusion.base import FusionBlock, check_pair
from payload_app.detect.fusion.registry import register_fusion


def _to_tokens(x: Tensor) -> Tensor:
    """(B, C, H, W) -> (B, H*W, C)."""
    return x.flatten(2).transpose(1, 2)


def _to_map(t: Tensor, height: int, width: int) -> Tensor:
    """(B, H*W, C) -> (B, C, H, W)."""
    return t.transpose(1, 2).reshape(t.shape[0], t.shape[2], height, width)


def _check_heads(channels: int, num_heads: int) -> None:
    if num_heads < 1 or channels % num_heads:
        raise ValueError(f"num_heads={num_heads} must be >= 1 and divide channels={channels}")


class ContextCrossAttention(nn.Module):
    """Linear cross attention of CMX: each stream's tokens query the other's d x d context."""

    def __init__(self, channels: int, num_heads: int) -> None:
        super().__init__()
        _check_heads(channels, num_heads)
        self.num_heads = num_heads
        self.scale = (channels // num_heads) ** -0.5
        self.kv_a = nn.Linear(channels, 2 * channels, bias=False)
        self.kv_b = nn.Linear(channels, 2 * channels, bias=False)

    def _heads(self, t: Tensor) -> Tensor:
        b, n, c = t.shape
        return t.reshape(b, n, self.num_heads, c // self.num_heads).transpose(1, 2)  # B, h, N, d

    def _context(self, kv: Tensor) -> Tensor:
        k, v = kv.chunk(2, dim=-1)
        ctx = self._heads(k).transpose(-2, -1) @ self._heads(v)  # B, h, d, d
        return (ctx * self.scale).softmax(dim=-2)

    def forward(self, t_a: Tensor, t_b: Tensor) -> tuple[Tensor, Tensor]:
        ctx_a, ctx_b = self._context(self.kv_a(t_a)), self._context(self.kv_b(t_b))
        out_a = (self._heads(t_a) @ ctx_b).transpose(1, 2).flatten(2)
        out_b = (self._heads(t_b) @ ctx_a).transpose(1, 2).flatten(2)
        return out_a, out_b


class ChannelEmbed(nn.Module):
    """(B, 2C, H, W) -> (B, C, H, W): 1x1 residual + (1x1 -> dw 3x3 -> ReLU -> 1x1 -> BN), BN."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.residual = nn.Conv2d(2 * channels, channels, 1, bias=False)
        self.embed = nn.Sequential(
            nn.Conv2d(2 * channels, channels, 1),
            nn.Conv2d(channels, channels, 3, padding=1, groups=channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 1),
            nn.BatchNorm2d(channels),
        )
        self.norm = nn.BatchNorm2d(channels)

    def forward(self, z: Tensor) -> Tensor:
        out: Tensor = self.norm(self.residual(z) + self.embed(z))
        return out


class BiTEReference(nn.Module):
    """CMX-style token exchange: two (B, C, H, W) maps -> one fused (B, C, H, W) map."""

    def __init__(self, channels: int, num_heads: int) -> None:
        super().__init__()
        self.proj_a = nn.Linear(channels, 2 * channels)
        self.proj_b = nn.Linear(channels, 2 * channels)
        self.attn = ContextCrossAttention(channels, num_heads)
        self.end_a = nn.Linear(2 * channels, channels)
        self.end_b = nn.Linear(2 * channels, channels)
        self.norm_a = nn.LayerNorm(channels)
        self.norm_b = nn.LayerNorm(channels)
        self.channel_embed = ChannelEmbed(channels)

    def forward(self, x_a: Tensor, x_b: Tensor) -> Tensor:
        h, w = x_a.shape[-2:]
        t_a, t_b = _to_tokens(x_a), _to_tokens(x_b)
        keep_a, ex_a = F.relu(self.proj_a(t_a)).chunk(2, dim=-1)
        keep_b, ex_b = F.relu(self.proj_b(t_b)).chunk(2, dim=-1)
        got_a, got_b = self.attn(ex_a, ex_b)
        t_a = self.norm_a(t_a + self.end_a(torch.cat([keep_a, got_a], dim=-1)))
        t_b = self.norm_b(t_b + self.end_b(torch.cat([keep_b, got_b], dim=-1)))
        z = _to_map(torch.cat([t_a, t_b], dim=-1), int(h), int(w))
        out: Tensor = self.channel_embed(z)
        return out


class BiTEPaper(nn.Module):
    """Token softmax cross-attention (SDPA) + depthwise 3x3 + 1x1: two maps -> one map."""

    def __init__(self, channels: int, num_heads: int) -> None:
        super().__init__()
        _check_heads(channels, num_heads)
        self.num_heads = num_heads
        self.q_a, self.k_a, self.v_a = (nn.Linear(channels, channels) for _ in range(3))
        self.q_b, self.k_b, self.v_b = (nn.Linear(channels, channels) for _ in range(3))
        self.depthwise = nn.Conv2d(2 * channels, 2 * channels, 3, padding=1, groups=2 * channels)
        self.pointwise = nn.Conv2d(2 * channels, channels, 1)

    def _heads(self, t: Tensor) -> Tensor:
        b, n, c = t.shape
        return t.reshape(b, n, self.num_heads, c // self.num_heads).transpose(1, 2)

    def _attend(self, q: Tensor, k: Tensor, v: Tensor) -> Tensor:
        out = F.scaled_dot_product_attention(self._heads(q), self._heads(k), self._heads(v))
        return out.transpose(1, 2).flatten(2)

    def forward(self, x_a: Tensor, x_b: Tensor) -> Tensor:
        h, w = x_a.shape[-2:]
        t_a, t_b = _to_tokens(x_a), _to_tokens(x_b)
        new_a = t_a + self._attend(self.q_a(t_a), self.k_b(t_b), self.v_b(t_b))
        new_b = t_b + self._attend(self.q_b(t_b), self.k_a(t_a), self.v_a(t_a))
        z = _to_map(torch.cat([new_a, new_b], dim=-1), int(h), int(w))
        out: Tensor = self.pointwise(self.depthwise(z))
        return out


def build_bite(channels: int, *, num_heads: int, form: str) -> nn.Module:
    """BiTE of the given ``form`` (``reference`` or ``paper``)."""
    return BiTEReference(channels, num_heads) if form == "reference" else BiTEPaper(channels, num_heads)


@register_fusion("bite")
class BiTEFusion(FusionBlock):
    """BiTE-only ablation: token exchange of the raw streams, which pass on unchanged."""

    def __init__(self, channels: int, *, num_heads: int = 1, form: str = "reference") -> None:
        super().__init__()
        self.channels = channels
        self.bite = build_bite(channels, num_heads=num_heads, form=form)

    def forward(self, x_a: Tensor, x_b: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        check_pair(x_a, x_b, self.channels)
        return self.bite(x_a, x_b), x_a, x_b
