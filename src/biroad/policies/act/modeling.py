"""ACT, Action Chunking with Transformers (Zhao et al., RSS 2023), as a keypose baseline.

Architecture::

    image tokens   each camera (B, 3, H, W) --ResNet (shared by the cameras)--> (B, C, h, w) --1x1--> h*w tokens,
                   2D sine positions and a camera embedding; [token_xyz: + an embedding of the cell's world point]
                   [fine_tokens: 2h * 2w tokens, 1x1 of stage 3 + the upsampled 1x1 of stage 4]
    encoder        [z, state, instruction, image tokens] (DETR-style: positions added to queries and keys in
                   every layer, post-norm)
    decoder        K learned queries (one per future keypose) attend to themselves and to the encoder's output
    head           each query -> both arms' actions (2, 10)
    CVAE           (training) a transformer over [CLS, state, the K target actions] gives N(mu, sigma) of the
                   style variable z (32); z = 0 at test; loss = L1 + kl_weight * KL(N(mu, sigma) || N(0, 1))

Adapted to the suite (docs/policies.md): the chunk is the next K keyposes of both arms, not 100 joint targets;
each arm's action is the shared representation (normalised xyz, 6D rotation, gripper as +-1, thresholded at 0);
the instruction is one token (the mean of learned word embeddings; ACT has no language); the state token reads the
proprioception history.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from biroad.nn import load_weights
from biroad.policies.act.configuration import INFERENCE_FIELDS, PRESETS, TRAIN_DEFAULTS, ACTConfig
from biroad.policies.base import Policy, register_policy
from biroad.policies.common.actions import (
    ARM_ACTION,
    GRIP,
    POS,
    ROT,
    WorkspaceBounds,
    decode_actions,
    encode_keyposes,
    normalise_xyz,
)
from biroad.policies.common.geometry import depth_to_pcd
from biroad.policies.common.text import InstructionEmbedding

# -- the backbone: a ResNet in torchvision's names, so that its resnet18 weights load strictly ------------------


class FrozenBatchNorm2d(nn.Module):
    """Batch norm with fixed statistics and affine parameters (DETR's and ACT's, for pretrained backbones)."""

    def __init__(self, c: int) -> None:
        super().__init__()
        for name, value in (("weight", 1.0), ("bias", 0.0), ("running_mean", 0.0), ("running_var", 1.0)):
            self.register_buffer(name, torch.full((c,), value))
        self.register_buffer("num_batches_tracked", torch.zeros((), dtype=torch.long))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        scale = self.weight * (self.running_var + 1e-5).rsqrt()
        return x * scale[:, None, None] + (self.bias - self.running_mean * scale)[:, None, None]


def _norm(kind: str, c: int) -> nn.Module:
    return FrozenBatchNorm2d(c) if kind == "batch" else nn.GroupNorm(min(8, c), c)


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int, norm: str) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = _norm(norm, cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = _norm(norm, cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), _norm(norm, cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return F.relu(out + (x if self.downsample is None else self.downsample(x)))


class ResNet(nn.Module):
    """ResNet without its classifier: ``(B, 3, H, W)`` -> ``(B, widths[-1], H / s, W / s)``, s = 32 (16 without
    the max-pool). ``widths=(64, 128, 256, 512), blocks=(2, 2, 2, 2)`` is ResNet-18."""

    def __init__(self, widths: tuple[int, ...], blocks: tuple[int, ...], norm: str, maxpool: bool) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, widths[0], 7, 2, 3, bias=False)
        self.bn1 = _norm(norm, widths[0])
        self.maxpool = nn.MaxPool2d(3, 2, 1) if maxpool else nn.Identity()
        cin = widths[0]
        for i, (w, n) in enumerate(zip(widths, blocks, strict=True)):
            stage = [BasicBlock(cin if j == 0 else w, w, (1 if i == 0 else 2) if j == 0 else 1, norm) for j in range(n)]
            setattr(self, f"layer{i + 1}", nn.Sequential(*stage))
            cin = w

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.stages(x)[-1]

    def stages(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The third and the last stage's feature maps (strides s / 2 and s)."""
        x = self.maxpool(F.relu(self.bn1(self.conv1(x))))
        c3 = self.layer3(self.layer2(self.layer1(x)))
        return c3, self.layer4(c3)


# -- DETR-style transformer layers ----------------------------------------------------------------------------


class EncoderLayer(nn.Module):
    """Post-norm self-attention and feed-forward; ``pos`` is added to the queries and keys (DETR)."""

    def __init__(self, dim: int, heads: int, ff_dim: int, dropout: float) -> None:
        super().__init__()
        self.attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.ff = nn.Sequential(nn.Linear(dim, ff_dim), nn.ReLU(), nn.Dropout(dropout), nn.Linear(ff_dim, dim))
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        q = x + pos
        x = self.norm1(x + self.drop(self.attn(q, q, x, need_weights=False)[0]))
        return self.norm2(x + self.drop(self.ff(x)))


class DecoderLayer(nn.Module):
    """Post-norm self-attention among the queries, cross-attention to the memory, feed-forward (DETR)."""

    def __init__(self, dim: int, heads: int, ff_dim: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.ff = nn.Sequential(nn.Linear(dim, ff_dim), nn.ReLU(), nn.Dropout(dropout), nn.Linear(ff_dim, dim))
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.drop = nn.Dropout(dropout)

    def forward(self, tgt: torch.Tensor, query_pos: torch.Tensor, memory: torch.Tensor, pos: torch.Tensor):
        q = tgt + query_pos
        tgt = self.norm1(tgt + self.drop(self.self_attn(q, q, tgt, need_weights=False)[0]))
        cross = self.cross_attn(tgt + query_pos, memory + pos, memory, need_weights=False)[0]
        tgt = self.norm2(tgt + self.drop(cross))
        return self.norm3(tgt + self.drop(self.ff(tgt)))


def sine_2d(h: int, w: int, dim: int, device: torch.device) -> torch.Tensor:
    """DETR's 2D sine position embedding ``(h * w, dim)``: half the channels for y, half for x (normalised)."""
    half = dim // 2
    freqs = 10_000.0 ** (2 * (torch.arange(half, device=device) // 2) / half)
    ys = (torch.arange(h, device=device, dtype=torch.float32) + 1) / h * 2 * math.pi
    xs = (torch.arange(w, device=device, dtype=torch.float32) + 1) / w * 2 * math.pi

    def embed(v: torch.Tensor) -> torch.Tensor:
        a = v[:, None] / freqs
        return torch.stack([a[:, 0::2].sin(), a[:, 1::2].cos()], dim=-1).flatten(1)

    pos = torch.cat([embed(ys)[:, None].expand(h, w, half), embed(xs)[None].expand(h, w, half)], dim=-1)
    return pos.flatten(0, 1)


def sine_1d(n: int, dim: int, device: torch.device) -> torch.Tensor:
    """The fixed 1D sine table ``(n, dim)`` (the CVAE encoder's positions, as ACT's)."""
    position = torch.arange(n, device=device, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, dim, 2, device=device, dtype=torch.float32) * (-math.log(10_000.0) / dim))
    table = torch.zeros(n, dim, device=device)
    table[:, 0::2] = torch.sin(position * div)
    table[:, 1::2] = torch.cos(position * div)[:, : dim // 2]
    return table


class ACT(WorkspaceBounds, Policy):
    """See the module docstring."""

    def __init__(self, config: ACTConfig) -> None:
        super().__init__(config)
        cfg = config
        d, k = cfg.dim, cfg.action_horizon
        self.backbone = ResNet(cfg.backbone_widths, cfg.backbone_blocks, cfg.backbone_norm, cfg.backbone_maxpool)
        self.input_proj = nn.Conv2d(cfg.backbone_widths[-1], d, 1)
        self.fine_proj = nn.Conv2d(cfg.backbone_widths[2], d, 1) if cfg.fine_tokens else None
        self.camera_embed = nn.Embedding(len(cfg.cameras), d)
        self.token_xyz = nn.Sequential(nn.Linear(3, d), nn.ReLU(), nn.Linear(d, d)) if cfg.token_xyz else None
        self.instruction = InstructionEmbedding(cfg.instructions, d)
        self.state_proj = nn.Linear(cfg.nhist * 2 * ARM_ACTION, d)
        self.latent_proj = nn.Linear(cfg.latent_dim, d)
        self.extra_pos = nn.Embedding(3, d)  # the positions of the z, state and instruction tokens
        self.encoder = nn.ModuleList(
            EncoderLayer(d, cfg.heads, cfg.ff_dim, cfg.dropout) for _ in range(cfg.encoder_layers)
        )
        self.queries = nn.Embedding(k, d)
        self.decoder = nn.ModuleList(
            DecoderLayer(d, cfg.heads, cfg.ff_dim, cfg.dropout) for _ in range(cfg.decoder_layers)
        )
        self.decoder_norm = nn.LayerNorm(d)
        self.action_head = nn.Linear(d, 2 * ARM_ACTION)
        if cfg.use_vae:
            self.vae_cls = nn.Embedding(1, d)
            self.vae_state = nn.Linear(cfg.nhist * 2 * ARM_ACTION, d)
            self.vae_action = nn.Linear(2 * ARM_ACTION, d)
            self.vae_encoder = nn.ModuleList(
                EncoderLayer(d, cfg.heads, cfg.ff_dim, cfg.dropout) for _ in range(cfg.vae_encoder_layers)
            )
            self.vae_out = nn.Linear(d, 2 * cfg.latent_dim)
        self.init_workspace()

    def load_pretrained(self) -> None:
        """The backbone from ``config.backbone_weights`` (torchvision's resnet18 names, no ``fc``), strictly."""
        if self.config.backbone_weights:
            load_weights(self.backbone, self.config.backbone_weights)

    # -- the observation's tokens (once per observation) ------------------------------------------------------

    def _state(self, obs: Mapping[str, Any]) -> torch.Tensor:
        proprio = obs["proprio"].float()[:, -self.config.nhist :]
        return encode_keyposes(proprio, self.pos_min, self.pos_max).flatten(1)  # (B, nhist * 2 * 10)

    def observation_tokens(self, obs: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        """The image and instruction tokens and the state token ``(B, 2 + ncam * h * w, D)`` with their positions."""
        self.check_fitted()
        cfg = self.config
        rgb = obs["rgb"]
        if rgb.dim() != 5 or rgb.shape[1] != len(cfg.cameras) or rgb.shape[-1] != cfg.image_size:
            raise ValueError(
                f"expected rgb of shape (B, {len(cfg.cameras)}, 3, {cfg.image_size}, {cfg.image_size}) for cameras "
                f"{cfg.cameras}, got {tuple(rgb.shape)}"
            )
        b, n = rgb.shape[:2]
        images = (rgb.flatten(0, 1).float() / 255.0 - IMAGENET_MEAN.to(rgb.device)) / IMAGENET_STD.to(rgb.device)
        c3, c4 = self.backbone.stages(images)
        feats = self.input_proj(c4)  # (B * ncam, D, h, w)
        if self.fine_proj is not None:  # one top-down step of a feature pyramid: (B * ncam, D, 2h, 2w)
            feats = self.fine_proj(c3) + F.interpolate(feats, size=c3.shape[-2:], mode="nearest")
        h, w = feats.shape[-2:]
        tokens = feats.flatten(2).transpose(1, 2).unflatten(0, (b, n))  # (B, ncam, h * w, D)
        pos = sine_2d(h, w, cfg.dim, rgb.device)[None, None] + self.camera_embed.weight[None, :, None]
        if self.token_xyz is not None:
            xyz = depth_to_pcd(obs["depth"].float(), obs["intrinsics"].float(), obs["extrinsics"].float(), cfg.stride)
            xyz = xyz.flatten(3).transpose(2, 3)  # (B, ncam, h * w, 3), row-major like the tokens
            xyz = torch.maximum(torch.minimum(xyz, self.pos_max + 0.1), self.pos_min - 0.1)
            tokens = tokens + self.token_xyz(normalise_xyz(xyz, self.pos_min, self.pos_max))
        text = self.instruction(obs["instruction"], device=rgb.device)  # (B, D)
        state = self.state_proj(self._state(obs))
        tokens = torch.cat([state[:, None], text[:, None], tokens.flatten(1, 2)], dim=1)
        pos = torch.cat([self.extra_pos.weight[None, 1:].expand(b, 2, -1), pos.expand(b, -1, -1, -1).flatten(1, 2)], 1)
        return tokens, pos

    def _decode(self, tokens: torch.Tensor, pos: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Actions ``(B, K, 2, 10)`` from the observation's tokens and the style variable ``z`` ``(B, latent)``."""
        b = tokens.shape[0]
        x = torch.cat([self.latent_proj(z)[:, None], tokens], dim=1)
        p = torch.cat([self.extra_pos.weight[None, :1].expand(b, 1, -1), pos], dim=1)
        for layer in self.encoder:
            x = layer(x, p)
        query_pos = self.queries.weight[None].expand(b, -1, -1)
        tgt = torch.zeros_like(query_pos)
        for layer in self.decoder:
            tgt = layer(tgt, query_pos, x, p)
        return self.action_head(self.decoder_norm(tgt)).unflatten(-1, (2, ARM_ACTION))

    def _posterior(self, obs: Mapping[str, Any], actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``mu``, ``logvar`` ``(B, latent)`` of z given the state and the K target actions (training only)."""
        b, k = actions.shape[:2]
        x = torch.cat(
            [
                self.vae_cls.weight[None].expand(b, 1, -1),
                self.vae_state(self._state(obs))[:, None],
                self.vae_action(actions.flatten(2)),
            ],
            dim=1,
        )
        p = sine_1d(k + 2, self.config.dim, x.device)[None].expand(b, -1, -1)
        for layer in self.vae_encoder:
            x = layer(x, p)
        mu, logvar = self.vae_out(x[:, 0]).chunk(2, dim=-1)
        return mu, logvar

    # -- the contract -----------------------------------------------------------------------------------------

    def compute_loss(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        cfg = self.config
        a = self.target_actions(batch, cfg.action_horizon)  # (B, K, 2, 10)
        tokens, pos = self.observation_tokens(batch)
        b = a.shape[0]
        if cfg.use_vae:
            mu, logvar = self._posterior(batch, a)
            eps = torch.randn(mu.shape, generator=batch.get("generator"), device=mu.device, dtype=mu.dtype)
            z = mu + (0.5 * logvar).exp() * eps
            kl = (-0.5 * (1 + logvar - mu.square() - logvar.exp())).sum(-1).mean()
        else:
            z, kl = a.new_zeros(b, cfg.latent_dim), a.new_zeros(())
        err = (self._decode(tokens, pos, z) - a).abs()  # (B, K, 2, 10)
        l1 = err.mean()
        info = {
            "loss/l1": l1.item(),
            "loss/kl": kl.item(),
            "loss/pos": err[..., POS].mean().item(),
            "loss/rot": err[..., ROT].mean().item(),
            "loss/gripper": err[..., GRIP].mean().item(),
        }
        return l1 + cfg.kl_weight * kl, info

    @torch.no_grad()
    def predict(self, obs: Mapping[str, Any], generator: torch.Generator | None = None) -> torch.Tensor:
        """The next ``action_horizon`` keyposes ``(B, K, 2, 8)`` with z = 0 (deterministic; ``generator`` unused)."""
        tokens, pos = self.observation_tokens(obs)
        z = tokens.new_zeros(tokens.shape[0], self.config.latent_dim)
        return decode_actions(self._decode(tokens, pos, z), self.pos_min, self.pos_max)


IMAGENET_MEAN = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
IMAGENET_STD = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)

register_policy(
    "act",
    config=ACTConfig,
    presets=PRESETS,
    display_name="ACT",
    train_defaults=TRAIN_DEFAULTS,
    inference_fields=INFERENCE_FIELDS,
)(ACT)

__all__ = ["ACT", "ACTConfig"]
