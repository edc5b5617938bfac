"""DP3, 3D Diffusion Policy (Ze et al., RSS 2024), as a keypose baseline.

Architecture::

    point cloud   depth of every camera -> world xyz (every pcd_stride-th pixel) -> cropped to the workspace ->
                  num_points farthest-point samples (B, P, 3), normalised
    encoders      PointNet: per point Linear-LayerNorm-ReLU 64-128-256, max over points, Linear-LayerNorm -> 64;
                  state MLP over the proprioception history -> 64; the instruction (mean word embedding) -> 64
    denoiser      a conditional 1D U-Net over the K keyposes (channels: both arms' actions, 2 x 10), every residual
                  block FiLM-modulated by [diffusion-step embedding, the three features]
    diffusion     DDPM training, the network predicts the clean actions (``prediction_type="sample"``), MSE;
                  DDIM sampling in ``inference_steps`` steps (diffusers' schedulers)

Adapted to the suite (docs/policies.md): the horizon is the next K keyposes of both arms, not low-level actions;
each arm's action is the shared representation (normalised xyz, 6D rotation, gripper +-1, thresholded at 0); the
cloud comes from the three cameras' depth; an instruction embedding joins the condition (DP3 has no language).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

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
from biroad.policies.common.geometry import PerObservationCache, depth_to_pcd, farthest_point_sampling
from biroad.policies.common.text import InstructionEmbedding
from biroad.policies.dp3.configuration import INFERENCE_FIELDS, PRESETS, TRAIN_DEFAULTS, DP3Config


def _schedulers(cfg: DP3Config):
    """diffusers' DDPM (training: ``add_noise``) and DDIM (sampling) schedulers of one noise schedule."""
    from diffusers.schedulers.scheduling_ddim import DDIMScheduler
    from diffusers.schedulers.scheduling_ddpm import DDPMScheduler

    common = {
        "num_train_timesteps": cfg.train_timesteps,
        "beta_schedule": cfg.beta_schedule,
        "clip_sample": True,
        "prediction_type": "sample",
    }
    return DDPMScheduler(**common, variance_type="fixed_small"), DDIMScheduler(**common, set_alpha_to_one=True)


# -- the conditional 1D U-Net (diffusion_policy's layout) -------------------------------------------------------


class Conv1dBlock(nn.Sequential):
    def __init__(self, cin: int, cout: int, kernel: int, groups: int) -> None:
        super().__init__(nn.Conv1d(cin, cout, kernel, padding=kernel // 2), nn.GroupNorm(groups, cout), nn.Mish())


class FiLMResidualBlock(nn.Module):
    """Two conv blocks; the condition gives a per-channel scale and bias after the first (FiLM)."""

    def __init__(self, cin: int, cout: int, cond_dim: int, kernel: int, groups: int) -> None:
        super().__init__()
        self.block1, self.block2 = Conv1dBlock(cin, cout, kernel, groups), Conv1dBlock(cout, cout, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * cout))
        self.residual = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, bias = self.film(cond)[..., None].chunk(2, dim=1)
        return self.block2(self.block1(x) * scale + bias) + self.residual(x)


def step_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding ``(B, dim)`` of integer diffusion steps ``t`` ``(B,)``."""
    half = dim // 2
    freqs = torch.exp(-math.log(10_000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / (half - 1))
    a = t.float()[:, None] * freqs
    return torch.cat([a.sin(), a.cos()], dim=-1)


class ConditionalUnet1D(nn.Module):
    """``(B, C, K)`` noisy actions, steps ``(B,)``, condition ``(B, G)`` -> ``(B, C, K)``."""

    def __init__(self, channels: int, cond_dim: int, down_dims: tuple[int, ...], kernel: int, groups: int,
                 step_dim: int) -> None:  # fmt: skip
        super().__init__()
        self.step_dim = step_dim
        self.step_mlp = nn.Sequential(nn.Linear(step_dim, 4 * step_dim), nn.Mish(), nn.Linear(4 * step_dim, step_dim))
        c = step_dim + cond_dim
        dims = (channels, *down_dims)
        pairs = list(itertools.pairwise(dims))
        self.down = nn.ModuleList()
        for i, (cin, cout) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.down.append(nn.ModuleList([
                FiLMResidualBlock(cin, cout, c, kernel, groups),
                FiLMResidualBlock(cout, cout, c, kernel, groups),
                nn.Identity() if last else nn.Conv1d(cout, cout, 3, 2, 1),
            ]))  # fmt: skip
        mid = down_dims[-1]
        self.mid = nn.ModuleList([FiLMResidualBlock(mid, mid, c, kernel, groups) for _ in range(2)])
        self.up = nn.ModuleList()
        for cin, cout in reversed(pairs[1:]):
            self.up.append(nn.ModuleList([
                FiLMResidualBlock(2 * cout, cin, c, kernel, groups),
                FiLMResidualBlock(cin, cin, c, kernel, groups),
                nn.ConvTranspose1d(cin, cin, 4, 2, 1),
            ]))  # fmt: skip
        self.final = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel, groups), nn.Conv1d(down_dims[0], channels, 1)
        )

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        c = torch.cat([self.step_mlp(step_embedding(t, self.step_dim)), cond], dim=-1)
        skips = []
        for block1, block2, down in self.down:
            x = block2(block1(x, c), c)
            skips.append(x)
            x = down(x)
        for block in self.mid:
            x = block(x, c)
        for block1, block2, up in self.up:
            x = up(block2(block1(torch.cat([x, skips.pop()], dim=1), c), c))
        return self.final(x)


class DP3(WorkspaceBounds, Policy):
    """See the module docstring."""

    def __init__(self, config: DP3Config) -> None:
        super().__init__(config)
        cfg = config
        self.point_mlp = nn.Sequential(
            nn.Linear(3, 64), nn.LayerNorm(64), nn.ReLU(),
            nn.Linear(64, 128), nn.LayerNorm(128), nn.ReLU(),
            nn.Linear(128, 256), nn.LayerNorm(256), nn.ReLU(),
        )  # fmt: skip
        self.point_proj = nn.Sequential(nn.Linear(256, cfg.encoder_dim), nn.LayerNorm(cfg.encoder_dim))
        self.state_mlp = nn.Sequential(
            nn.Linear(cfg.nhist * 2 * ARM_ACTION, cfg.state_dim), nn.ReLU(), nn.Linear(cfg.state_dim, cfg.state_dim)
        )
        self.instruction = InstructionEmbedding(cfg.instructions, cfg.instruction_dim)
        cond = cfg.encoder_dim + cfg.state_dim + cfg.instruction_dim
        self.unet = ConditionalUnet1D(
            2 * ARM_ACTION, cond, cfg.down_dims, cfg.kernel_size, cfg.n_groups, cfg.step_embed_dim
        )
        self._train_sched, self._sample_sched = _schedulers(cfg)
        self._point_cache = PerObservationCache(cfg.point_cache_mb)  # training's sampled clouds (``sample_points``)
        self.init_workspace()

    # -- the condition (once per observation) -----------------------------------------------------------------

    def sample_points(self, obs: Mapping[str, Any], keep: bool = False) -> torch.Tensor:
        """``num_points`` farthest-point samples ``(B, P, 3)`` of the cameras' cloud inside the workspace bounds
        widened by ``crop_margin`` (normalised coordinates). Points outside stand in as copies of a kept one.

        In training, each observation's samples are kept after their first use (``point_cache_mb``), keyed by the
        bytes of its depth, intrinsics and extrinsics and the crop: a row seen again (every epoch) skips the
        sampling, most of a step's time otherwise; an augmented observation has other bytes, so its own entry.
        ``keep``: also outside training (validation, whose rows come back every time it runs)."""
        depth, intr, extr = obs["depth"].float(), obs["intrinsics"].float(), obs["extrinsics"].float()
        if not ((self.training or keep) and self.config.point_cache_mb):
            return self._sample_points(depth, intr, extr)
        crop = torch.cat([self.pos_min, self.pos_max]).detach().cpu().numpy().tobytes()
        return self._point_cache(self._sample_points, depth, intr, extr, extra=crop)

    def _sample_points(self, depth: torch.Tensor, intr: torch.Tensor, extr: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        pcd = depth_to_pcd(depth, intr, extr, cfg.pcd_stride)
        points = pcd.permute(0, 1, 3, 4, 2).flatten(1, 3)  # (B, N, 3)
        lo, hi = self.pos_min - cfg.crop_margin, self.pos_max + cfg.crop_margin
        inside = ((points >= lo) & (points <= hi)).all(-1)  # (B, N)
        first = inside.float().argmax(dim=1)  # a kept point (the first), or point 0 if none is
        stand_in = points[torch.arange(points.shape[0], device=points.device), first][:, None]
        points = torch.where(inside[..., None], points, stand_in)
        idx = farthest_point_sampling(points, cfg.num_points)
        points = torch.gather(points, 1, idx[..., None].expand(-1, -1, 3))
        return normalise_xyz(points, self.pos_min, self.pos_max)

    def condition(self, obs: Mapping[str, Any], keep: bool = False) -> torch.Tensor:
        """The FiLM condition ``(B, encoder_dim + state_dim + instruction_dim)``; ``keep``: see ``sample_points``."""
        self.check_fitted()
        cloud = self.point_proj(self.point_mlp(self.sample_points(obs, keep)).amax(dim=1))
        proprio = encode_keyposes(obs["proprio"].float()[:, -self.config.nhist :], self.pos_min, self.pos_max)
        state = self.state_mlp(proprio.flatten(1))
        text = self.instruction(obs["instruction"], device=cloud.device)
        return torch.cat([cloud, state, text], dim=-1)

    # -- the contract -----------------------------------------------------------------------------------------

    def compute_loss(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        return self._loss(batch, self.condition(batch))

    @torch.no_grad()
    def predict(self, obs: Mapping[str, Any], generator: torch.Generator | None = None) -> torch.Tensor:
        """The next ``action_horizon`` keyposes ``(B, K, 2, 8)``: DDIM from noise drawn from ``generator``."""
        return self._sample(self.condition(obs), generator)

    @torch.no_grad()
    def loss_and_predict(
        self, batch: Mapping[str, Any], generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, dict[str, float], torch.Tensor]:
        """Validation: the condition computed once for the loss and the prediction, the cloud's samples kept for
        the next validation of the same rows; the same numbers as ``compute_loss`` then ``predict``."""
        cond = self.condition(batch, keep=True)
        loss, info = self._loss(batch, cond)
        return loss, info, self._sample(cond, generator)

    def _loss(self, batch: Mapping[str, Any], cond: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        cfg = self.config
        a = self.target_actions(batch, cfg.action_horizon)  # (B, K, 2, 10)
        x0 = a.flatten(2).transpose(1, 2)  # (B, 20, K)
        gen = batch.get("generator")
        noise = torch.randn(x0.shape, generator=gen, device=x0.device, dtype=x0.dtype)
        t = torch.randint(0, cfg.train_timesteps, (x0.shape[0],), generator=gen, device=x0.device)
        noisy = self._train_sched.add_noise(x0, noise, t)
        pred = self.unet(noisy, t, cond)
        err = (pred - x0).square().transpose(1, 2).unflatten(-1, (2, ARM_ACTION))  # (B, K, 2, 10)
        info = {
            "loss/pos": err[..., POS].mean().item(),
            "loss/rot": err[..., ROT].mean().item(),
            "loss/gripper": err[..., GRIP].mean().item(),
        }
        return err.mean(), info

    def _sample(self, cond: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        cfg = self.config
        b = cond.shape[0]
        x = torch.randn((b, 2 * ARM_ACTION, cfg.action_horizon), generator=generator, device=cond.device)
        sched = self._sample_sched
        sched.set_timesteps(cfg.inference_steps, device=cond.device)
        for t in sched.timesteps:
            out = self.unet(x, t.expand(b), cond)
            x = sched.step(out, t, x).prev_sample
        actions = x.transpose(1, 2).unflatten(-1, (2, ARM_ACTION))  # (B, K, 2, 10)
        return decode_actions(actions, self.pos_min, self.pos_max)


register_policy(
    "dp3",
    config=DP3Config,
    presets=PRESETS,
    display_name="DP3",
    train_defaults=TRAIN_DEFAULTS,
    inference_fields=INFERENCE_FIELDS,
)(DP3)

__all__ = ["DP3", "DP3Config"]
