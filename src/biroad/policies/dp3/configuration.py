"""Configuration and presets of the DP3 baseline (3D Diffusion Policy)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from biroad.constants import DEFAULT_CAMERAS, DEFAULT_IMAGE_SIZE, DEFAULT_NHIST
from biroad.policies.base import TrainDefaults

BETA_SCHEDULES = ("squaredcos_cap_v2", "linear", "scaled_linear")


@dataclass(frozen=True)
class DP3Config:
    """Every field of the architecture; saved with each checkpoint and used to rebuild it."""

    # observation interface
    cameras: tuple[str, ...] = DEFAULT_CAMERAS  # their depth maps make the point cloud
    image_size: int = DEFAULT_IMAGE_SIZE
    nhist: int = DEFAULT_NHIST  # proprioception history (DP3: 2 observation steps)
    instructions: tuple[str, ...] = ()  # the instruction embedding's vocabulary (DP3 has no language)
    action_horizon: int = 4  # K: the U-Net's horizon, the next K keyposes (padded with the episode's last)

    # the point cloud: xyz only, every ``pcd_stride``-th pixel of each camera, cropped to the workspace bounds
    # widened by ``crop_margin`` (m), ``num_points`` farthest-point samples
    pcd_stride: int = 2
    crop_margin: float = 0.05
    num_points: int = 1024
    # training only: each observation's samples kept after its first use (as DP3 samples its clouds once, when it
    # preprocesses a dataset), up to this many MB; the same points, the sampling skipped. 0: sample every time
    point_cache_mb: int = 512

    # encoders: DP3's PointNet (per-point MLP 64-128-256 with layer norm, max-pool, a projection), a state MLP,
    # the instruction (the mean of learned word embeddings); together the U-Net's FiLM condition
    encoder_dim: int = 64
    state_dim: int = 64
    instruction_dim: int = 64

    # the conditional 1D U-Net over the K keyposes (diffusion_policy's, as DP3 uses it)
    down_dims: tuple[int, ...] = (512, 1024, 2048)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128

    # diffusion (diffusers' schedulers): DDPM training with sample prediction, DDIM sampling
    train_timesteps: int = 100
    inference_steps: int = 10
    beta_schedule: str = "squaredcos_cap_v2"

    def __post_init__(self) -> None:
        if self.beta_schedule not in BETA_SCHEDULES:
            raise ValueError(f"beta_schedule must be one of {BETA_SCHEDULES}, got {self.beta_schedule!r}")
        if isinstance(self.action_horizon, bool) or not isinstance(self.action_horizon, int) or self.action_horizon < 1:
            raise ValueError(
                f"action_horizon is a number of keyposes, a whole number >= 1, got {self.action_horizon!r}"
            )
        levels = 2 ** (len(self.down_dims) - 1)
        if self.action_horizon % levels:
            raise ValueError(
                f"action_horizon {self.action_horizon} must be divisible by {levels}: the U-Net halves it "
                f"{len(self.down_dims) - 1} times (down_dims {self.down_dims}); pad the horizon or use fewer levels"
            )
        if not 1 <= self.inference_steps <= self.train_timesteps:
            raise ValueError(f"inference_steps must be 1 to train_timesteps ({self.train_timesteps})")
        if isinstance(self.point_cache_mb, bool) or not isinstance(self.point_cache_mb, int) or self.point_cache_mb < 0:
            raise ValueError(f"point_cache_mb is a size in MB, a whole number >= 0, got {self.point_cache_mb!r}")
        if self.image_size % self.pcd_stride:
            raise ValueError(f"image_size {self.image_size} must be divisible by pcd_stride {self.pcd_stride}")

    def label_name(self) -> str:
        return "DP3"

    def replace(self, **changes: Any) -> DP3Config:
        return dataclasses.replace(self, **changes)


def _preset(base: dict[str, Any]):
    def make(**overrides: Any) -> DP3Config:
        return DP3Config(**{**base, **overrides})

    return make


# ``paper``: DP3's (1024 points, a 512-1024-2048 U-Net); ``cpu``: 512 points and a narrow U-Net; ``debug``: tests.
PRESETS = {
    "debug": _preset(
        {
            "image_size": 32,
            "pcd_stride": 4,
            "num_points": 16,
            "encoder_dim": 8,
            "state_dim": 8,
            "instruction_dim": 8,
            "down_dims": (8, 16),
            "n_groups": 4,
            "step_embed_dim": 8,
            "train_timesteps": 10,
            "inference_steps": 3,
            "action_horizon": 2,
        }
    ),
    "cpu": _preset({"pcd_stride": 4, "num_points": 512, "down_dims": (64, 128, 256)}),
    "paper": _preset({}),
}

INFERENCE_FIELDS: tuple[str, ...] = ("inference_steps",)

# ``paper``: DP3's recipe (lr 1e-4, batch 128, EMA); ``cpu``: the same optimiser at a higher rate, a shorter run.
TRAIN_DEFAULTS: dict[str, TrainDefaults] = {
    "debug": TrainDefaults(lr=1e-3, batch_size=4, steps=4),
    "cpu": TrainDefaults(lr=5e-4, batch_size=32, steps=6000, ema_decay=0.999),
    "paper": TrainDefaults(lr=1e-4, batch_size=128, steps=100_000, warmup_steps=500, ema_decay=0.9999),
}
