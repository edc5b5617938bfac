"""Configuration and presets of the PerAct2-style baseline (a voxel Perceiver with one latent half per arm)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from biroad.constants import DEFAULT_CAMERAS, DEFAULT_IMAGE_SIZE, DEFAULT_NHIST
from biroad.policies.base import TrainDefaults


@dataclass(frozen=True)
class PerAct2Config:
    """Every field of the architecture; saved with each checkpoint and used to rebuild it."""

    # observation interface
    cameras: tuple[str, ...] = DEFAULT_CAMERAS  # their RGB-D makes the voxel grid
    image_size: int = DEFAULT_IMAGE_SIZE
    nhist: int = DEFAULT_NHIST  # proprioception history, tiled onto the voxel tokens
    instructions: tuple[str, ...] = ()  # the instruction tokens' vocabulary (set by training)
    action_horizon: int = 1  # the next keypose (PerAct2 predicts one); no other value

    # the voxel grid over the workspace bounds: per voxel mean xyz, mean rgb, occupancy, its index (10 channels)
    grid: int = 100  # voxels per side (PerAct2: 100^3)
    pcd_stride: int = 1  # every pcd_stride-th pixel of each camera goes into the grid
    voxel_dim: int = 64  # channels of the full-resolution features
    voxel_kernel: int = 3  # the first convolution's kernel (PerAct: 3)
    patch: int = 5  # 3D patch side: (grid / patch)^3 voxel tokens (PerAct: 5)

    # the Perceiver: latents split into one half per arm (self-attention within each half, then over all)
    input_dim: int = 128  # voxel and instruction tokens
    latents: int = 2048
    latent_dim: int = 512
    depth: int = 6
    heads: int = 8
    dropout: float = 0.1

    # the decoding cross-attention per arm, each arm's tokens from its own latent half (PerAct2's two decoders;
    # the upsampling and the dense layers shared, a heat map each), or one over all latents for both heat maps
    arm_decoders: bool = False

    # 3^3 convolutions over the tokens at the patch resolution after the decoding cross-attention (residual): each
    # token reads its neighbours, as PerAct's decoder convolutions do at full resolution, so a target in free air
    # (above a part: a pre-grasp) can be placed from the part's token below it; 0: none (PerAct)
    token_convs: int = 0

    # the heads: per arm a heat-map over the voxels (translation), rotation bins per Euler angle, the gripper
    rotation_bins: int = 72  # 5 degrees (PerAct)
    head_dim: int = 256
    # the heat-map's target: 0 is PerAct's one-hot voxel; > 0 a Gaussian over the voxel centres around the target,
    # its standard deviation in voxels (RVT's smoothed heat maps), so that voxels near the target are not pushed
    # down as hard as far ones
    heatmap_sigma: float = 0.0

    # SE(3) augmentation while training (PerAct): the scene, the proprioception and the targets moved together by
    # a translation of up to ``aug_translation`` (m, per axis) and a turn of up to ``aug_yaw`` (degrees) about the
    # vertical through the workspace centre; a sample whose moved targets would leave the grid is left as it is
    aug_translation: float = 0.125
    aug_yaw: float = 45.0

    def __post_init__(self) -> None:
        if self.action_horizon != 1:
            raise ValueError(
                f"PerAct2 predicts the next keypose only: action_horizon must be 1, got {self.action_horizon}"
            )
        if self.grid % self.patch:
            raise ValueError(f"grid ({self.grid}) must be a multiple of patch ({self.patch})")
        if self.latents % 2:
            raise ValueError(f"latents ({self.latents}) must be even: one half per arm")
        if self.latent_dim % self.heads or self.input_dim % self.heads:
            raise ValueError(f"latent_dim and input_dim must be multiples of heads ({self.heads})")
        if self.token_convs < 0:
            raise ValueError(f"token_convs is a number of convolution layers (0: none), got {self.token_convs}")
        if self.heatmap_sigma < 0:
            raise ValueError(f"heatmap_sigma is a standard deviation in voxels (0: one-hot), got {self.heatmap_sigma}")
        if self.image_size % self.pcd_stride:
            raise ValueError(f"image_size {self.image_size} must be divisible by pcd_stride {self.pcd_stride}")

    def label_name(self) -> str:
        return "PerAct2"

    def replace(self, **changes: Any) -> PerAct2Config:
        return dataclasses.replace(self, **changes)


def _preset(base: dict[str, Any]):
    def make(**overrides: Any) -> PerAct2Config:
        return PerAct2Config(**{**base, **overrides})

    return make


# ``paper``: PerAct2's (100^3, 2048 x 512 latents, depth 6); ``cpu``: a 32^3 grid and a small Perceiver, the eight
# per-task models together about one flow-actor training on 2 cores (docs/policies.md); ``debug``: tests.
PRESETS = {
    "debug": _preset(
        {
            "image_size": 32,
            "grid": 8,
            "pcd_stride": 2,
            "voxel_dim": 4,
            "voxel_kernel": 1,
            "patch": 4,
            "input_dim": 8,
            "latents": 4,
            "latent_dim": 8,
            "depth": 1,
            "heads": 2,
            "rotation_bins": 8,
            "head_dim": 8,
        }
    ),
    "cpu": _preset(
        {
            # voxels of 1.8 x 3.6 x 1.5 cm over the suite's workspace; a 40^3 grid cost 1.9x the step (2.64x the flow
            # actor's against 1.37x, benchmarks/step_cost.py), 8 x 1000 steps of it 3.6x one flow-actor training
            "grid": 32,
            "pcd_stride": 2,
            "voxel_dim": 16,
            "voxel_kernel": 1,  # a pointwise first layer: a 3^3 one at this grid costs most of the step
            "patch": 4,
            "input_dim": 64,
            "latents": 64,
            "latent_dim": 128,
            "depth": 2,
            "heads": 4,
            "head_dim": 128,
            "aug_translation": 0.05,  # the suite's workspace is a table's end, smaller than RLBench's
            "aug_yaw": 15.0,
            # a Gaussian heat-map target: at 750 steps a family the handover's validation error 21.0 -> 6.1 cm and
            # the two arms' heat maps apart (docs/results/baselines.md)
            "heatmap_sigma": 2.0,
            # at 750 steps the validation error 6.1 -> 3.2 cm (handover), 6.0 -> 4.5 (plate), and an arm sets off at
            # the first keypose, where without them both stay (docs/results/baselines.md); +15% a step
            "token_convs": 2,
            # arm_decoders stays off here: at 750 steps it reads the configuration no better (the reversed plate's
            # left arm still sets off, the reversed handover's right arm stays) and costs 44% more a step
            # (docs/results/baselines.md)
        }
    ),
    "paper": _preset({"arm_decoders": True}),
}

INFERENCE_FIELDS: tuple[str, ...] = ()

# ``paper``: PerAct2's recipe (LAMB at 5e-4 there; AdamW here, batch 16 across its GPUs); ``cpu``: per task, 750 steps,
# so the eight families' models together take the flow actor's 6,000 multitask steps (each family its eighth).
TRAIN_DEFAULTS: dict[str, TrainDefaults] = {
    "debug": TrainDefaults(lr=1e-3, batch_size=4, steps=4),
    "cpu": TrainDefaults(lr=5e-4, batch_size=16, steps=750, warmup_steps=75),
    "paper": TrainDefaults(lr=5e-4, batch_size=16, steps=100_000, warmup_steps=3000),
}
