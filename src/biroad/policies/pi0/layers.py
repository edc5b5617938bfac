"""The building blocks of the π0-style policy: a ViT patchifier and a transformer of two experts.

``MixtureTransformer`` is π0's "two experts in one transformer" (Black et al. 2024, §3; openpi's Gemma with a
list of configs): the prefix (images and instruction) runs through the VLM's weights, the suffix (state and
actions) through a narrower action expert with weights of its own, and in every layer both streams attend
together, each with its own query/key/value projections into the same heads. Gemma's layer: RMSNorm (scale
``1 + w``), rotary positions on queries and keys, grouped-query attention, a gated GELU feed-forward, a final
RMSNorm. The prefix's keys and values can be cached (``prefix_cache``) and reused by every denoising step,
since the prefix never attends to the suffix.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class ExpertSize:
    """One expert's widths; the experts of one transformer share depth, heads and head size."""

    width: int
    mlp_dim: int


class RMSNorm(nn.Module):
    """Gemma's RMSNorm: ``x / rms(x) * (1 + w)``, ``w`` initialised at zero."""

    def __init__(self, dim: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(dim))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        var = x.float().square().mean(-1, keepdim=True)
        return (x.float() * torch.rsqrt(var + self.eps) * (1.0 + self.weight.float())).type_as(x)


def rope_angles(positions: torch.Tensor, head_dim: int, max_wavelength: float = 10_000.0):
    """``cos, sin`` ``(B, S, 1, head_dim / 2)`` of Gemma's rotary encoding at integer ``positions`` ``(B, S)``."""
    half = head_dim // 2
    freq = max_wavelength ** (-torch.arange(half, device=positions.device, dtype=torch.float32) * 2 / head_dim)
    angle = positions.float()[..., None, None] * freq
    return angle.cos(), angle.sin()


def rope(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotate ``x`` ``(B, S, H, D)`` by the angles of ``rope_angles``."""
    half = x.shape[-1] // 2
    x1, x2 = x[..., :half].float(), x[..., half:].float()
    return torch.cat([x1 * cos - x2 * sin, x2 * cos + x1 * sin], dim=-1).type_as(x)


class ExpertLayer(nn.Module):
    """One expert's weights of one layer: norms, projections into the shared heads, feed-forward."""

    def __init__(self, size: ExpertSize, heads: int, kv_heads: int, head_dim: int) -> None:
        super().__init__()
        self.heads, self.kv_heads, self.head_dim = heads, kv_heads, head_dim
        self.attn_norm = RMSNorm(size.width)
        self.q = nn.Linear(size.width, heads * head_dim, bias=False)
        self.kv = nn.Linear(size.width, 2 * kv_heads * head_dim, bias=False)
        self.o = nn.Linear(heads * head_dim, size.width, bias=False)
        self.mlp_norm = RMSNorm(size.width)
        self.gate_up = nn.Linear(size.width, 2 * size.mlp_dim, bias=False)
        self.down = nn.Linear(size.mlp_dim, size.width, bias=False)

    def qkv(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Queries ``(B, S, H, D)`` and keys, values ``(B, S, Hkv, D)`` of the normalised stream ``x``."""
        h = self.attn_norm(x)
        q = self.q(h).unflatten(-1, (self.heads, self.head_dim))
        k, v = self.kv(h).unflatten(-1, (2, self.kv_heads, self.head_dim)).unbind(-3)
        return q, k, v

    def finish(self, x: torch.Tensor, attended: torch.Tensor) -> torch.Tensor:
        """``x`` after its attention output ``(B, S, H * D)`` and the feed-forward, both residual."""
        x = x + self.o(attended)
        gate, up = self.gate_up(self.mlp_norm(x)).chunk(2, dim=-1)
        return x + self.down(F.gelu(gate, approximate="tanh") * up)


class MixtureTransformer(nn.Module):
    """``depth`` layers of two experts (0: prefix, 1: suffix) attending together; a final norm each.

    ``forward(prefix, suffix, mask, positions)`` runs both streams (either may be None); ``mask`` ``(B, Sq, Sk)``
    is True where a query may attend a key, over the keys of [cached prefix ‖ prefix ‖ suffix]. ``cache`` (from
    ``prefix_cache``) stands in for the prefix stream. ``after_layer(i, suffix)`` may rewrite the suffix stream
    after layer ``i`` (BiRoAD on the suffix hidden states).
    """

    def __init__(self, sizes: tuple[ExpertSize, ExpertSize], *, depth: int, heads: int, kv_heads: int, head_dim: int):
        super().__init__()
        if heads % kv_heads:
            raise ValueError(f"heads ({heads}) must be a multiple of kv_heads ({kv_heads})")
        self.layers = nn.ModuleList(
            nn.ModuleList(ExpertLayer(s, heads, kv_heads, head_dim) for s in sizes) for _ in range(depth)
        )
        self.final_norms = nn.ModuleList(RMSNorm(s.width) for s in sizes)
        self.group, self.head_dim = heads // kv_heads, head_dim

    def _attend(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``q`` ``(B, Sq, H, D)``, ``k, v`` ``(B, Sk, Hkv, D)``, ``mask`` ``(B, Sq, Sk)`` -> ``(B, Sq, H * D)``."""
        if self.group > 1:
            k = k.repeat_interleave(self.group, dim=2)
            v = v.repeat_interleave(self.group, dim=2)
        out = F.scaled_dot_product_attention(
            q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2), attn_mask=mask[:, None]
        )  # (B, H, Sq, D)
        return out.transpose(1, 2).flatten(2)

    def forward(
        self,
        prefix: torch.Tensor | None,
        suffix: torch.Tensor | None,
        mask: torch.Tensor,
        positions: torch.Tensor,
        *,
        cache: list[tuple[torch.Tensor, torch.Tensor]] | None = None,
        after_layer=None,
    ) -> tuple[torch.Tensor | None, torch.Tensor | None, list[tuple[torch.Tensor, torch.Tensor]]]:
        """The normalised outputs of both streams and every layer's prefix keys and values (after rotary)."""
        streams = [prefix, suffix]
        new_cache: list[tuple[torch.Tensor, torch.Tensor]] = []
        cos, sin = rope_angles(positions, self.head_dim)
        for i, experts in enumerate(self.layers):
            qs, ks, vs, lengths = [], [], [], []
            for x, layer in zip(streams, experts, strict=True):
                if x is None:
                    lengths.append(0)
                    continue
                q, k, v = layer.qkv(x)
                qs.append(q)
                ks.append(k)
                vs.append(v)
                lengths.append(x.shape[1])
            q = rope(torch.cat(qs, dim=1), cos, sin)
            k = rope(torch.cat(ks, dim=1), cos, sin)
            v = torch.cat(vs, dim=1)
            if prefix is not None:
                new_cache.append((k[:, : lengths[0]], v[:, : lengths[0]]))
            if cache is not None:
                k = torch.cat([cache[i][0], k], dim=1)
                v = torch.cat([cache[i][1], v], dim=1)
            attended = self._attend(q, k, v, mask).split([n for n in lengths if n], dim=1)
            outs = iter(attended)
            streams = [None if x is None else e.finish(x, next(outs)) for x, e in zip(streams, experts, strict=True)]
            if after_layer is not None and streams[1] is not None:
                streams[1] = after_layer(i, streams[1])
        outs = [None if x is None else norm(x) for x, norm in zip(streams, self.final_norms, strict=True)]
        return outs[0], outs[1], new_cache


def block_mask(valid: torch.Tensor, blocks: torch.Tensor) -> torch.Tensor:
    """π0's block-causal attention mask ``(B, S, S)``: token ``i`` attends token ``j`` where ``j`` is valid and
    ``blocks[j] <= blocks[i]``. ``valid`` ``(B, S)``; ``blocks`` ``(S,)`` or ``(B, S)``, the cumulative sum of the
    block starts (big_vision's ``mask_ar``): tokens of one block see each other and every earlier block."""
    blocks = blocks.expand_as(valid)
    return (blocks[:, None, :] <= blocks[:, :, None]) & valid[:, None, :]


def conv_stem(patch: int, width: int) -> nn.Sequential:
    """A patchifier of convolutions: a 4 x 4 stride-4 patchify, then 3 x 3 stride-2 convolutions (widths doubling up
    to ``width``) and a 1 x 1 projection: a ViT's patches with the locality of a CNN (Xiao et al. 2021, "Early
    convolutions help transformers see better"), for a ViT trained from scratch on little data."""
    n = int(math.log2(patch // 4)) if patch >= 4 else -1
    if n < 0 or 4 * 2**n != patch:
        raise ValueError(f"a convolutional stem needs a patch size of 4 times a power of two, got {patch}")
    widths = [max(width // 2 ** (n - i), 8) for i in range(n + 1)]

    def norm(c: int) -> nn.Module:
        return nn.GroupNorm(math.gcd(8, c), c)

    layers: list[nn.Module] = [nn.Conv2d(3, widths[0], 4, stride=4), norm(widths[0]), nn.GELU()]
    for c_in, c in itertools.pairwise(widths):
        layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), norm(c), nn.GELU()]
    return nn.Sequential(*layers, nn.Conv2d(widths[-1], width, 1))


class PatchViT(nn.Module):
    """A ViT image encoder: patches (one linear patchifier, SigLIP's, or a convolutional stem), learned positions,
    pre-norm encoder layers, a final norm and a projection to the VLM's width (SigLIP's layout).

    ``forward(images)``: ``(N, 3, H, W)`` float in [-1, 1] -> tokens ``(N, (H / patch)^2, out_dim)``.
    """

    def __init__(
        self,
        *,
        image_size: int,
        patch: int,
        width: int,
        depth: int,
        heads: int,
        mlp_dim: int,
        out_dim: int,
        stem: str = "patch",
    ) -> None:
        super().__init__()
        if image_size % patch:
            raise ValueError(f"image_size {image_size} must be divisible by the patch size {patch}")
        if stem not in ("patch", "conv"):
            raise ValueError(f"stem must be 'patch' or 'conv', got {stem!r}")
        self.patchify = nn.Conv2d(3, width, patch, stride=patch) if stem == "patch" else conv_stem(patch, width)
        n = (image_size // patch) ** 2
        self.pos = nn.Parameter(torch.randn(1, n, width) / math.sqrt(width))
        layer = nn.TransformerEncoderLayer(
            width, heads, mlp_dim, dropout=0.0, activation="gelu", batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(layer, depth, enable_nested_tensor=False) if depth else None
        self.norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, out_dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = self.patchify(images).flatten(2).transpose(1, 2) + self.pos  # (N, patches, width)
        if self.encoder is not None:
            x = self.encoder(x)
        return self.head(self.norm(x))


def posemb_sincos(t: torch.Tensor, dim: int, min_period: float = 4e-3, max_period: float = 4.0) -> torch.Tensor:
    """π0's sine-cosine embedding ``(B, dim)`` of flow times ``t`` ``(B,)`` in [0, 1]."""
    fraction = torch.linspace(0.0, 1.0, dim // 2, device=t.device)
    period = min_period * (max_period / min_period) ** fraction
    angle = t.float()[:, None] * (2 * math.pi / period)
    return torch.cat([angle.sin(), angle.cos()], dim=-1)
