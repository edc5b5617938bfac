"""Attention with 3D rotary relative position encoding and adaptive layer norm.

* ``Rotary3D``: queries and keys are rotated by angles proportional to their tokens' x, y, z
  coordinates (metres), so attention logits depend on *relative* 3D positions only (3DFA's 3D
  rotary encoding). Within each head, ``6 * (head_dim // 6)`` dims are rotated (one frequency band
  per axis and pair), any remainder is left as it is, so the relative property holds exactly for
  any head size.
* ``AttentionBlock``: pre-norm attention (self or cross) + feed-forward, each optionally modulated by a
  conditioning vector (adaLN-Zero: shift, scale and a gate initialised at zero, as in DiT), which is
  how the denoising time and the proprioception steer the action head.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class Rotary3D(nn.Module):
    """Rotary encoding of 3D positions; wavelengths from 2 cm to 2 m, spread over the heads.

    Each head rotates ``6 * (head_dim // 6)`` of its dims, one frequency band per axis and dim pair;
    the bands of different heads differ (band ``k`` goes to head ``k % heads``), so together the heads
    see ``heads * (head_dim // 6)`` bands per axis even when a head is small.
    """

    def __init__(
        self, head_dim: int, heads: int = 1, min_wavelength: float = 0.02, max_wavelength: float = 2.0
    ) -> None:
        super().__init__()
        self.pairs = head_dim // 6  # frequency bands per axis and head
        self.rotated = 6 * self.pairs
        if self.pairs == 0:
            raise ValueError(f"3D rotary encoding needs a head size of at least 6, got {head_dim}")
        bands = heads * self.pairs
        wl = torch.logspace(math.log10(min_wavelength), math.log10(max_wavelength), bands)
        freqs = (2 * math.pi / wl).view(self.pairs, heads).T  # (heads, pairs): band k -> head k % heads
        self.register_buffer("freqs", freqs.contiguous(), persistent=False)
        # the angles as one matrix product, position (3,) -> (heads * 3 * pairs): each output is one coordinate
        # times one frequency, the other terms exact zeros, so the product equals the broadcast one bit for bit
        # (and takes a third of its time: a broadcast over innermost sizes of 2 and 3 does not vectorise)
        proj = torch.zeros(3, heads, 3, self.pairs)
        for axis in range(3):
            proj[axis, :, axis, :] = freqs
        self.register_buffer("_angle_proj", proj.flatten(1), persistent=False)

    def angles(self, pos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``cos, sin`` of shape ``(B, N, heads, 3 * pairs)`` for positions ``(B, N, 3)``: the angle of head
        ``h``, axis ``i``, band ``p`` is ``pos[..., i] * freqs[h, p]``."""
        a = (pos @ self._angle_proj.to(pos.dtype)).unflatten(-1, (self.freqs.shape[0], -1))
        return a.cos(), a.sin()

    def rotate(self, x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
        """Rotate ``x`` ``(B, N, heads, head_dim)``, the layout a projection gives: all operands of the products
        then share one memory order (with heads before tokens, a step's rotations take about a fifth longer). The
        two halves are copied out first: products over contiguous operands run as one vectorised loop, about twice
        as fast forward and backward as over the strided slices, with the same results."""
        h = self.rotated // 2
        x1, x2, rest = x[..., :h].contiguous(), x[..., h : self.rotated].contiguous(), x[..., self.rotated :]
        return torch.cat([x1 * cos - x2 * sin, x1 * sin + x2 * cos, rest], dim=-1)


class AttentionBlock(nn.Module):
    """``x <- x + attn(x, ctx)``, ``x <- x + ff(x)``; pre-norm, optional 3D rotary and adaLN-Zero.

    Shapes: ``x`` ``(B, N, C)``, ``ctx`` ``(B, M, C)`` (None: self-attention), positions ``(B, N, 3)``
    and ``(B, M, 3)``, ``cond`` ``(B, C_cond)``.
    """

    def __init__(
        self,
        dim: int,
        heads: int,
        *,
        ff_mult: float = 1.0,
        cross: bool = False,
        rotary: bool = False,
        cond_dim: int | None = None,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"embedding dim {dim} is not divisible by {heads} heads")
        self.heads, self.head_dim, self.cross = heads, dim // heads, cross
        self.rotary = Rotary3D(self.head_dim, heads) if rotary else None
        affine = cond_dim is None
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=affine)
        self.norm_ctx = nn.LayerNorm(dim) if cross else None
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=affine)
        hidden = max(dim, round(ff_mult * dim))
        self.ff = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Dropout(dropout), nn.Linear(hidden, dim))
        self.dropout = dropout
        self.ada = None
        if cond_dim is not None:
            self.ada = nn.Linear(cond_dim, 6 * dim)
            nn.init.zeros_(self.ada.weight)
            nn.init.zeros_(self.ada.bias)

    def _heads(self, x: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape
        return x.view(b, n, self.heads, self.head_dim)  # (B, N, heads, head_dim)

    def _keys_values(self, src: torch.Tensor, src_pos: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        k, v = (self._heads(t) for t in self.kv(src).chunk(2, dim=-1))
        if self.rotary is not None:
            if src_pos is None:
                raise ValueError("a rotary block needs token positions")
            k = self.rotary.rotate(k, *self.rotary.angles(src_pos))
        return k.transpose(1, 2), v.transpose(1, 2)  # (B, heads, M, head_dim)

    def context(self, ctx: torch.Tensor, ctx_pos: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """A cross block's keys and values of ``ctx``: they depend on the context only, so a caller that attends
        to one context several times (the denoising steps of one observation) computes them once and passes
        them as ``forward(..., ctx_kv=...)``; the result is the same as passing ``ctx``."""
        if not self.cross:
            raise ValueError("only a cross-attention block has a context")
        return self._keys_values(self.norm_ctx(ctx), ctx_pos)

    def forward(
        self,
        x: torch.Tensor,
        *,
        ctx: torch.Tensor | None = None,
        pos: torch.Tensor | None = None,
        ctx_pos: torch.Tensor | None = None,
        cond: torch.Tensor | None = None,
        key_padding: torch.Tensor | None = None,
        ctx_kv: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """``key_padding`` ``(B, M)`` (or ``(B, N)`` for self-attention): True marks keys to ignore. A cross block
        takes ``ctx`` (and ``ctx_pos``), or their ``context(ctx, ctx_pos)`` as ``ctx_kv``."""
        if self.ada is not None:
            if cond is None:
                raise ValueError("this block is conditioned: pass cond")
            sh1, sc1, g1, sh2, sc2, g2 = self.ada(cond)[:, None].chunk(6, dim=-1)
        else:
            sh1 = sc1 = sh2 = sc2 = 0.0
            g1 = g2 = 1.0
        h = self.norm1(x) * (1 + sc1) + sh1
        q = self._heads(self.q(h))
        if self.rotary is not None:
            if pos is None:
                raise ValueError("a rotary block needs token positions")
            q = self.rotary.rotate(q, *self.rotary.angles(pos))
        if not self.cross:
            k, v = self._keys_values(h, pos)
        elif ctx_kv is not None:
            k, v = ctx_kv
        elif ctx is None:
            raise ValueError("a cross-attention block needs ctx (or ctx_kv)")
        else:
            k, v = self.context(ctx, ctx_pos)
        q = q.transpose(1, 2)  # (B, heads, N, head_dim)
        mask = None if key_padding is None else ~key_padding[:, None, None, :]  # True = attend
        a = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0)
        a = a.transpose(1, 2).reshape(x.shape)
        x = x + g1 * self.out(a)
        h = self.norm2(x) * (1 + sc2) + sh2
        return x + g2 * self.ff(h)


def sinusoidal(t: torch.Tensor, dim: int, scale: float = 1000.0) -> torch.Tensor:
    """Sinusoidal embedding ``(B, dim)`` of scalars ``t`` ``(B,)`` in [0, 1]."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    a = (scale * t.float())[:, None] * freqs
    emb = torch.cat([a.sin(), a.cos()], dim=-1)
    return F.pad(emb, (0, dim - 2 * half))
