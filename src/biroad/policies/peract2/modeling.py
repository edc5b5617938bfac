"""A PerAct2-style policy (Grotz et al., 2024; PerAct, Shridhar et al., 2022) as a keypose baseline.

Architecture::

    voxels      the cameras' RGB-D -> world points -> a grid^3 voxel grid over the workspace bounds, per voxel:
                mean xyz (normalised), mean rgb, occupancy, its own index (10 channels)
    tokens      Conv3d (voxel_kernel) -> full-resolution features; Conv3d (patch, stride patch) -> (grid/patch)^3
                voxel tokens + a learned 3D position; the proprioception embedded and tiled onto every token;
                instruction tokens (learned word embeddings)
    Perceiver   latents (one half per arm) cross-attend to the tokens; each layer: self-attention within each
                half, then over all latents; the tokens cross-attend back to the latents
    heads       per arm: a heat-map over the voxels (the translation: upsampled tokens joined with the
                full-resolution features; ``token_convs``: 3^3 convolutions over the tokens before that;
                ``arm_decoders``: each arm's tokens decoded from its own latent half, as PerAct2); from the dense
                features' max and the arm's latent half: Euler-angle bins (x, y, z) and the gripper; cross-entropy
                on each; argmax at inference
    SE(3) aug   while training, the scene, the proprioception and the targets moved together (PerAct)

Adapted to the suite (docs/policies.md): the grid spans the workspace bounds fitted from the training keyposes;
a bimanual keypose is both arms' heads; collision-avoidance flags are not predicted (the suite's executor plans
straight lines); the proprioception history is tiled, not only the current gripper state.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import roma
import torch
import torch.nn.functional as F
from torch import nn

from biroad.policies.base import Policy, register_policy
from biroad.policies.common.actions import ARM_ACTION, WorkspaceBounds, encode_keyposes, normalise_xyz
from biroad.policies.common.geometry import depth_to_pcd
from biroad.policies.common.text import Tokenizer, build_vocab, words
from biroad.policies.peract2.configuration import INFERENCE_FIELDS, PRESETS, TRAIN_DEFAULTS, PerAct2Config

VOXEL_CHANNELS = 10  # mean xyz, mean rgb, occupancy, voxel index


def _pointwise(conv: nn.Conv3d, x: torch.Tensor) -> torch.Tensor:
    """A 1^3 ``conv`` applied to channels-last voxels ``(B, V, C_in)``: ``(B, V, C_out)``."""
    return F.linear(x, conv.weight.flatten(1), conv.bias)


class Attention(nn.Module):
    """Pre-norm attention (self or cross, with its own key width) and a feed-forward, both residual."""

    def __init__(self, dim: int, heads: int, dropout: float, kv_dim: int | None = None) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.kv_norm = nn.LayerNorm(kv_dim) if kv_dim else None
        self.attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True, kdim=kv_dim, vdim=kv_dim)
        self.ff = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, 4 * dim), nn.GELU(), nn.Linear(4 * dim, dim))

    def forward(self, x: torch.Tensor, ctx: torch.Tensor | None = None, mask: torch.Tensor | None = None):
        q = self.norm(x)
        kv = q if ctx is None else self.kv_norm(ctx)
        x = x + self.attn(q, kv, kv, attn_mask=mask, need_weights=False)[0]
        return x + self.ff(x)


def euler_bins(quat_xyzw: torch.Tensor, bins: int) -> torch.Tensor:
    """The bin ``(..., 3)`` of each of the quaternions' Euler angles (xyz, in [-pi, pi))."""
    angles = roma.unitquat_to_euler("xyz", roma.quat_normalize(quat_xyzw))
    return (torch.floor((angles + math.pi) / (2 * math.pi) * bins).long()) % bins


def bins_to_quat(idx: torch.Tensor, bins: int) -> torch.Tensor:
    """Unit quaternions (xyzw, w >= 0) of Euler-angle bins ``(..., 3)`` (each bin's centre)."""
    angles = (idx.float() + 0.5) * (2 * math.pi / bins) - math.pi
    q = roma.euler_to_unitquat("xyz", angles)
    return torch.where(q[..., 3:] < 0, -q, q)


class PerAct2(WorkspaceBounds, Policy):
    """See the module docstring."""

    def __init__(self, config: PerAct2Config) -> None:
        super().__init__(config)
        cfg = config
        g = cfg.grid // cfg.patch
        self.voxel_conv = nn.Sequential(
            nn.Conv3d(VOXEL_CHANNELS, cfg.voxel_dim, cfg.voxel_kernel, padding=cfg.voxel_kernel // 2), nn.GELU()
        )
        self.patchify = nn.Conv3d(cfg.voxel_dim, cfg.input_dim, cfg.patch, stride=cfg.patch)
        self.token_pos = nn.Parameter(torch.randn(g**3, cfg.input_dim) * 0.02)
        self.proprio = nn.Linear(cfg.nhist * 2 * ARM_ACTION, cfg.input_dim)
        self.fuse = nn.Linear(2 * cfg.input_dim, cfg.input_dim)  # a token and the tiled proprioception
        vocab = build_vocab(cfg.instructions or ("",))
        self.tokenizer = Tokenizer(vocab, max([len(words(s)) for s in cfg.instructions] + [1]))
        self.word_embed = nn.Embedding(len(vocab), cfg.input_dim)
        self.word_pos = nn.Parameter(torch.randn(self.tokenizer.max_len, cfg.input_dim) * 0.02)
        self.latent = nn.Parameter(torch.randn(cfg.latents, cfg.latent_dim) * 0.02)
        self.arm_embed = nn.Parameter(torch.zeros(2, cfg.latent_dim))  # which half is which arm's
        self.encode_cross = Attention(cfg.latent_dim, 1, cfg.dropout, kv_dim=cfg.input_dim)
        self.within = nn.ModuleList(Attention(cfg.latent_dim, cfg.heads, cfg.dropout) for _ in range(cfg.depth))
        self.across = nn.ModuleList(Attention(cfg.latent_dim, cfg.heads, cfg.dropout) for _ in range(cfg.depth))
        if cfg.arm_decoders:  # PerAct2: each arm's tokens decoded from its own latent half
            self.arm_decode_cross = nn.ModuleList(
                Attention(cfg.input_dim, 1, cfg.dropout, kv_dim=cfg.latent_dim) for _ in range(2)
            )
        else:
            self.decode_cross = Attention(cfg.input_dim, 1, cfg.dropout, kv_dim=cfg.latent_dim)
        self.token_convs = nn.ModuleList(
            nn.Sequential(
                nn.GroupNorm(1, cfg.input_dim), nn.Conv3d(cfg.input_dim, cfg.input_dim, 3, padding=1), nn.GELU()
            )
            for _ in range(cfg.token_convs)
        )
        self.upsample = nn.ConvTranspose3d(cfg.input_dim, cfg.voxel_dim, cfg.patch, stride=cfg.patch)
        self.dense = nn.Sequential(nn.Conv3d(2 * cfg.voxel_dim, cfg.voxel_dim, 1), nn.GELU())
        self.heatmap = nn.Conv3d(cfg.voxel_dim, 2, 1)  # one translation heat-map per arm
        head_in, head_out = cfg.voxel_dim + cfg.latent_dim, 3 * cfg.rotation_bins + 2
        self.arm_heads = nn.ModuleList(
            nn.Sequential(nn.Linear(head_in, cfg.head_dim), nn.GELU(), nn.Linear(cfg.head_dim, head_out))
            for _ in range(2)
        )
        half = cfg.latents // 2
        arm = torch.arange(cfg.latents) // half
        self.register_buffer("within_mask", arm[:, None] != arm[None, :], persistent=False)  # True: blocked
        # every voxel's integer coordinates (G^3, 3), as floats, in the flat order: the grid's index channel and the
        # Gaussian targets read them
        self.register_buffer("voxel_cells", self.cell_of(torch.arange(cfg.grid**3)).float(), persistent=False)
        self.init_workspace()

    # -- the voxel grid ---------------------------------------------------------------------------------------

    def scene_points(self, obs: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        """World points ``(B, N, 3)`` and their colours ``(B, N, 3)`` in [0, 1] (every ``pcd_stride``-th pixel)."""
        s = self.config.pcd_stride
        pcd = depth_to_pcd(obs["depth"].float(), obs["intrinsics"].float(), obs["extrinsics"].float(), s)
        rgb = obs["rgb"][..., s // 2 :: s, s // 2 :: s].float() / 255.0
        return pcd.permute(0, 1, 3, 4, 2).flatten(1, 3), rgb.permute(0, 1, 3, 4, 2).flatten(1, 3)

    def voxelize(self, points: torch.Tensor, colours: torch.Tensor) -> torch.Tensor:
        """The voxel grid ``(B, G^3, 10)``, channels last, voxels in patch-major order (``flat_of``), of the points
        inside the bounds."""
        g = self.config.grid
        b = points.shape[0]
        cell = torch.floor((points - self.pos_min) / (self.pos_max - self.pos_min) * g).long()
        inside = ((cell >= 0) & (cell < g)).all(-1)
        flat = self.flat_of(cell.clamp(0, g - 1))
        flat = torch.where(inside, flat, torch.full_like(flat, g**3))  # a spill voxel, dropped below
        feats = torch.cat(
            [normalise_xyz(points, self.pos_min, self.pos_max), colours, torch.ones_like(points[..., :1])], -1
        )
        sums = feats.new_zeros(b, g**3 + 1, 7).scatter_add_(1, flat[..., None].expand(-1, -1, 7), feats)[:, : g**3]
        count = sums[..., 6:7]
        mean = sums[..., :6] / count.clamp(min=1.0)
        index = (self.voxel_cells + 0.5) / g * 2 - 1  # (G^3, 3)
        return torch.cat([mean, (count > 0).float(), index.expand(b, -1, -1)], dim=-1)  # (B, G^3, 10)

    # Voxels are numbered patch by patch (patches in x, y, z order, then the voxels inside a patch in x, y, z
    # order), so that a patch's voxels are contiguous: the patch convolution and its transpose are then matrix
    # products on a view, with no permutation of the full-resolution features.

    def flat_of(self, cell: torch.Tensor) -> torch.Tensor:
        """The flat (patch-major) index of integer voxel coordinates ``(..., 3)``."""
        p = self.config.patch
        g = self.config.grid // p
        q, r = cell // p, cell % p
        return ((q[..., 0] * g + q[..., 1]) * g + q[..., 2]) * p**3 + (r[..., 0] * p + r[..., 1]) * p + r[..., 2]

    def cell_of(self, flat: torch.Tensor) -> torch.Tensor:
        """The integer voxel coordinates ``(..., 3)`` of flat (patch-major) indices."""
        p = self.config.patch
        g = self.config.grid // p
        patch, within = flat // p**3, flat % p**3
        q = torch.stack([patch // (g * g), (patch // g) % g, patch % g], dim=-1)
        r = torch.stack([within // (p * p), (within // p) % p, within % p], dim=-1)
        return q * p + r

    def to_volume(self, x: torch.Tensor) -> torch.Tensor:
        """Channels-last voxels ``(B, G^3, C)`` (patch-major) as a volume ``(B, C, G, G, G)`` (x, y, z)."""
        p, c, b = self.config.patch, x.shape[-1], x.shape[0]
        g = self.config.grid // p
        v = x.reshape(b, g, g, g, p, p, p, c).permute(0, 7, 1, 4, 2, 5, 3, 6)
        return v.reshape(b, c, g * p, g * p, g * p)

    def from_volume(self, v: torch.Tensor) -> torch.Tensor:
        """The inverse of ``to_volume``."""
        p, b, c = self.config.patch, v.shape[0], v.shape[1]
        g = self.config.grid // p
        x = v.reshape(b, c, g, p, g, p, g, p).permute(0, 2, 4, 6, 3, 5, 7, 1)
        return x.reshape(b, (g * p) ** 3, c)

    def voxel_of(self, xyz: torch.Tensor) -> torch.Tensor:
        """Flat voxel indices of world positions ``(..., 3)`` (clamped into the grid)."""
        g = self.config.grid
        cell = torch.floor((xyz - self.pos_min) / (self.pos_max - self.pos_min) * g).long().clamp(0, g - 1)
        return self.flat_of(cell)

    def voxel_centre(self, flat: torch.Tensor) -> torch.Tensor:
        g = self.config.grid
        cell = self.cell_of(flat).float()
        return self.pos_min + (cell + 0.5) / g * (self.pos_max - self.pos_min)

    # -- SE(3) augmentation -----------------------------------------------------------------------------------

    def _augment(self, points, proprio, target, gen):
        """Move the scene, the proprioception and the targets by one random yaw and translation per sample
        (about the workspace centre); a sample whose targets would leave the bounds keeps its pose."""
        cfg = self.config
        b, device = points.shape[0], points.device
        yaw = (torch.rand(b, generator=gen, device=device) * 2 - 1) * math.radians(cfg.aug_yaw)
        shift = (torch.rand(b, 3, generator=gen, device=device) * 2 - 1) * cfg.aug_translation
        centre = (self.pos_min + self.pos_max) / 2
        rot = roma.rotvec_to_rotmat(F.pad(yaw[:, None], (2, 0)))  # (B, 3, 3) about z
        quat = roma.rotmat_to_unitquat(rot)

        def move(p, extra_dims):
            r = rot.view(b, *([1] * extra_dims), 3, 3)
            return (r @ (p - centre)[..., None])[..., 0] + centre + shift.view(b, *([1] * extra_dims), 3)

        def turn(q, extra_dims):
            return roma.quat_product(quat.view(b, *([1] * extra_dims), 4).expand_as(q), q)

        new_target = torch.cat([move(target[..., :3], 2), turn(target[..., 3:7], 2), target[..., 7:]], -1)
        ok = ((new_target[..., :3] >= self.pos_min) & (new_target[..., :3] <= self.pos_max)).flatten(1).all(1)
        new_proprio = torch.cat([move(proprio[..., :3], 2), turn(proprio[..., 3:7], 2), proprio[..., 7:]], -1)
        keep = ok.view(b, 1, 1, 1)
        return (
            torch.where(ok.view(b, 1, 1), move(points, 1), points),
            torch.where(keep, new_proprio, proprio),
            torch.where(keep, new_target, target),
        )

    # -- the network ------------------------------------------------------------------------------------------

    def forward_heads(self, obs: Mapping[str, Any], points, colours, proprio) -> tuple[torch.Tensor, torch.Tensor]:
        """Heat-map logits ``(B, 2, G^3)`` and per arm rotation and gripper logits ``(B, 2, 3 * bins + 2)``."""
        self.check_fitted()
        cfg = self.config
        b = points.shape[0]
        full = self._full_resolution(self.voxelize(points, colours))  # (B, G^3, C0)
        tokens = self._patchify(full) + self.token_pos  # (B, g^3, D)
        state = self.proprio(encode_keyposes(proprio, self.pos_min, self.pos_max).flatten(1))
        tokens = self.fuse(torch.cat([tokens, state[:, None].expand_as(tokens)], dim=-1))
        ids, pad = self.tokenizer(list(obs["instruction"]), device=points.device)
        words_ = self.word_embed(ids) + self.word_pos[: ids.shape[1]]
        inputs = torch.cat([tokens, words_], dim=1)
        half = cfg.latents // 2
        latents = (self.latent + self.arm_embed.repeat_interleave(half, dim=0)).expand(b, -1, -1)
        key_pad = torch.cat([pad.new_zeros(b, tokens.shape[1]), pad], dim=1)
        latents = self.encode_cross(latents, inputs, mask=_pad_mask(key_pad, latents.shape[1], 1))
        for within, across in zip(self.within, self.across, strict=True):
            latents = across(within(latents, mask=self.within_mask))
        halves = latents.unflatten(1, (2, half))  # (B, 2, half, latent_dim)
        if cfg.arm_decoders:  # both arms' decoders as one batch of 2B from here on: (arm, sample)
            tokens = torch.cat([dec(tokens, halves[:, a]) for a, dec in enumerate(self.arm_decode_cross)])
        else:
            tokens = self.decode_cross(tokens, latents)
        up = self._upsample(self._token_convs(tokens))  # (B or 2B, G^3, C0)
        # the dense layer on [up, full] as two products: the skip's once, whatever the decoders (B or 2B)
        weight = self.dense[0].weight.flatten(1)
        c0 = up.shape[-1]
        skip = F.linear(full, weight[:, c0:], self.dense[0].bias)  # (B, G^3, C0)
        dense = F.gelu((F.linear(up, weight[:, :c0]).unflatten(0, (-1, b)) + skip).flatten(0, 1))
        logits = _pointwise(self.heatmap, dense)  # (B or 2B, G^3, 2): channel a is arm a's heat map
        pooled = dense.amax(1)  # (B or 2B, C0)
        if cfg.arm_decoders:  # arm a's heat map and pooled features from arm a's decoder
            heat = torch.stack([logits[a * b : (a + 1) * b, :, a] for a in range(2)], 1)  # (B, 2, G^3)
            pooled = pooled.unflatten(0, (2, b)).transpose(0, 1)  # (B, 2, C0)
        else:
            heat, pooled = logits.transpose(1, 2), pooled[:, None].expand(-1, 2, -1)
        arms = halves.mean(2)  # (B, 2, latent_dim)
        rest = torch.stack(
            [head(torch.cat([pooled[:, a], arms[:, a]], -1)) for a, head in enumerate(self.arm_heads)], 1
        )
        return heat, rest

    # The full-resolution layers are convolutions (their weights are Conv3d's, as PerAct's), computed channels last:
    # a 1^3 convolution is a matrix product over the channels, and a patch-sized convolution with that stride (or
    # its transpose) one over each patch's voxels, contiguous in the patch-major order. The same arithmetic, faster
    # on a CPU than 3D convolutions on (B, C, G, G, G) at a 40^3 grid (benchmarks/README.md); a test checks it
    # against the convolutions.

    def _full_resolution(self, grid: torch.Tensor) -> torch.Tensor:
        """``voxel_conv`` on the grid ``(B, G^3, 10)``: ``(B, G^3, C0)``."""
        conv = self.voxel_conv[0]
        if conv.kernel_size == (1, 1, 1):
            return F.gelu(_pointwise(conv, grid))
        return self.from_volume(self.voxel_conv(self.to_volume(grid)))

    def _patchify(self, full: torch.Tensor) -> torch.Tensor:
        """``patchify`` on ``(B, G^3, C0)``: the tokens ``(B, g^3, D)``, patches in x, y, z order."""
        b, p = full.shape[0], self.config.patch
        weight = self.patchify.weight.permute(0, 2, 3, 4, 1).flatten(1)  # (D, p^3 * C0): a patch's voxels, then C0
        return F.linear(full.reshape(b, -1, p**3 * full.shape[-1]), weight, self.patchify.bias)

    def _token_convs(self, tokens: torch.Tensor) -> torch.Tensor:
        """``token_convs`` (residual) on the tokens ``(B, g^3, D)``, patches in x, y, z order: the same shape."""
        if not len(self.token_convs):
            return tokens
        g = self.config.grid // self.config.patch
        vol = tokens.transpose(1, 2).reshape(tokens.shape[0], -1, g, g, g)
        for conv in self.token_convs:
            vol = vol + conv(vol)
        return vol.flatten(2).transpose(1, 2)

    def _upsample(self, tokens: torch.Tensor) -> torch.Tensor:
        """``upsample`` (a transposed convolution, kernel = stride = patch) on ``(B, g^3, D)``: ``(B, G^3, C0)``."""
        b, c = tokens.shape[0], self.upsample.out_channels
        weight = self.upsample.weight.permute(0, 2, 3, 4, 1).flatten(1)  # (D, p^3 * C0)
        return F.linear(tokens, weight.t()).reshape(b, -1, c) + self.upsample.bias

    def _inputs(self, obs: Mapping[str, Any]):
        points, colours = self.scene_points(obs)
        return points, colours, obs["proprio"].float()[:, -self.config.nhist :]

    # -- the contract -----------------------------------------------------------------------------------------

    def compute_loss(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        cfg = self.config
        target = batch["action"][:, 0].float()  # (B, 2, 8)
        points, colours, proprio = self._inputs(batch)
        if self.training and (cfg.aug_translation > 0 or cfg.aug_yaw > 0):
            points, proprio, moved = self._augment(points, proprio, target[:, None], batch.get("generator"))
            target = moved[:, 0]
        heat, rest = self.forward_heads(batch, points, colours, proprio)
        nb = cfg.rotation_bins
        voxel = self.voxel_of(target[..., :3]).flatten()
        nll = F.cross_entropy(heat.flatten(0, 1), voxel)
        trans = self._smoothed_ce(heat.flatten(0, 1), voxel) if cfg.heatmap_sigma > 0 else nll
        rot_logits = rest[..., : 3 * nb].unflatten(-1, (3, nb))  # (B, 2, 3, bins)
        rot = F.cross_entropy(rot_logits.flatten(0, 2), euler_bins(target[..., 3:7], nb).flatten())
        grip = F.cross_entropy(rest[..., 3 * nb :].flatten(0, 1), (target[..., 7] > 0.5).long().flatten())
        info = {"loss/translation": trans.item(), "loss/rotation": rot.item(), "loss/gripper": grip.item()}
        if cfg.heatmap_sigma > 0:
            info["loss/translation_nll"] = nll.item()  # the one-hot cross-entropy, comparable across sigmas
        return trans + rot + grip, info

    def _smoothed_ce(self, logits: torch.Tensor, voxel: torch.Tensor) -> torch.Tensor:
        """Cross-entropy of heat-map logits ``(N, G^3)`` against a Gaussian (``heatmap_sigma`` voxels) around each
        target voxel ``(N,)``, normalised over the grid."""
        d2 = (self.voxel_cells[None] - self.voxel_cells[voxel][:, None]).square().sum(-1)  # (N, G^3)
        soft = torch.softmax(-d2 / (2 * self.config.heatmap_sigma**2), dim=-1)
        return -(soft * F.log_softmax(logits, dim=-1)).sum(-1).mean()

    @torch.no_grad()
    def heatmaps(self, obs: Mapping[str, Any]) -> torch.Tensor:
        """Each arm's translation heat map ``(B, 2, G^3)``: probabilities over the voxels (``voxel_cells``' order)."""
        return self.forward_heads(obs, *self._inputs(obs))[0].softmax(-1)

    @torch.no_grad()
    def predict(self, obs: Mapping[str, Any], generator: torch.Generator | None = None) -> torch.Tensor:
        """The next keypose ``(B, 1, 2, 8)``: each arm's most likely voxel, rotation bins and gripper state."""
        heat, rest = self.forward_heads(obs, *self._inputs(obs))
        nb = self.config.rotation_bins
        xyz = self.voxel_centre(heat.argmax(-1))  # (B, 2, 3)
        quat = bins_to_quat(rest[..., : 3 * nb].unflatten(-1, (3, nb)).argmax(-1), nb)
        grip = rest[..., 3 * nb :].argmax(-1, keepdim=True).float()
        return torch.cat([xyz, quat, grip], dim=-1)[:, None]


def _pad_mask(key_pad: torch.Tensor, queries: int, heads: int) -> torch.Tensor:
    """An attention mask ``(B * heads, queries, keys)`` blocking the padded keys."""
    return key_pad[:, None, :].expand(-1, queries, -1).repeat_interleave(heads, dim=0)


register_policy(
    "peract2",
    config=PerAct2Config,
    presets=PRESETS,
    display_name="PerAct2",
    train_defaults=TRAIN_DEFAULTS,
    inference_fields=INFERENCE_FIELDS,
)(PerAct2)

__all__ = ["PerAct2", "PerAct2Config"]
