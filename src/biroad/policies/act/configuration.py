"""Configuration and presets of the ACT baseline (Action Chunking with Transformers)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from biroad.constants import DEFAULT_CAMERAS, DEFAULT_IMAGE_SIZE, DEFAULT_NHIST
from biroad.policies.base import TrainDefaults


@dataclass(frozen=True)
class ACTConfig:
    """Every field of the architecture; saved with each checkpoint and used to rebuild it."""

    # observation interface
    cameras: tuple[str, ...] = DEFAULT_CAMERAS
    image_size: int = DEFAULT_IMAGE_SIZE
    nhist: int = DEFAULT_NHIST  # proprioception history in the state token (ACT: the current joints)
    instructions: tuple[str, ...] = ()  # the instruction token's vocabulary (set by training)
    action_horizon: int = 4  # K: the decoder's queries, the next K keyposes (ACT: a chunk of 100 joint targets)

    # the image backbone: a ResNet per camera (paper: ResNet-18, ImageNet weights from ``backbone_weights``)
    backbone_widths: tuple[int, ...] = (64, 128, 256, 512)  # channels of the four stages
    backbone_blocks: tuple[int, ...] = (2, 2, 2, 2)  # basic blocks per stage (ResNet-18)
    backbone_norm: str = "batch"  # "batch" (frozen statistics with pretrained weights, as ACT) or "group"
    backbone_maxpool: bool = True  # the stem's max-pool (ResNet's): feature maps at 1/32 of the image, else 1/16
    backbone_weights: str | None = None  # a local safetensors file in torchvision's resnet18 names
    # tokens at the third stage's resolution (half the backbone's stride: 8 x 8 a camera at 128 x 128 with the
    # max-pool, where the last stage gives 4 x 4): a 1x1 projection of stage 3 plus the upsampled projection of
    # stage 4, one top-down step of a feature pyramid. Not in ACT (one level, stride 32); the backbone's cost is
    # unchanged, the transformer reads 4x the tokens (docs/policies.md)
    fine_tokens: bool = False
    # add an embedding of each feature-map cell's world position (from depth) to its token: not in ACT, which
    # reads RGB alone; a from-scratch model on a few hundred episodes may need it (docs/policies.md)
    token_xyz: bool = False

    # the transformer (DETR-style, post-norm; positions added to queries and keys in every layer)
    dim: int = 512
    heads: int = 8
    ff_dim: int = 3200
    encoder_layers: int = 4
    decoder_layers: int = 1  # ACT's code builds 7 and uses the first (its README says 1)
    dropout: float = 0.1

    # the conditional VAE: a style variable z from [CLS, state, the K actions], z = 0 at test
    latent_dim: int = 32
    vae_encoder_layers: int = 4
    kl_weight: float = 10.0
    use_vae: bool = True

    def __post_init__(self) -> None:
        if self.dim % self.heads:
            raise ValueError(f"dim ({self.dim}) must be a multiple of heads ({self.heads})")
        if len(self.backbone_widths) != 4 or len(self.backbone_blocks) != 4:
            raise ValueError(
                "backbone_widths and backbone_blocks give the four ResNet stages, e.g. (64, 128, 256, 512)"
            )
        if self.backbone_norm not in ("batch", "group"):
            raise ValueError(f"backbone_norm must be 'batch' or 'group', got {self.backbone_norm!r}")
        if isinstance(self.action_horizon, bool) or not isinstance(self.action_horizon, int) or self.action_horizon < 1:
            raise ValueError(
                f"action_horizon is a number of keyposes, a whole number >= 1, got {self.action_horizon!r}"
            )
        if self.image_size % self.backbone_stride:
            raise ValueError(
                f"image_size must be a multiple of {self.backbone_stride} (the backbone's stride), "
                f"got {self.image_size}"
            )

    @property
    def backbone_stride(self) -> int:
        """Image pixels per cell of the last stage's feature map."""
        return 32 if self.backbone_maxpool else 16

    @property
    def stride(self) -> int:
        """Image pixels per image token's cell (half the backbone's with ``fine_tokens``)."""
        return self.backbone_stride // 2 if self.fine_tokens else self.backbone_stride

    def label_name(self) -> str:
        return "ACT"

    def replace(self, **changes: Any) -> ACTConfig:
        return dataclasses.replace(self, **changes)


def _preset(base: dict[str, Any]):
    def make(**overrides: Any) -> ACTConfig:
        return ACTConfig(**{**base, **overrides})

    return make


# ``paper`` is ACT's (ResNet-18, d 512, 8 heads, FF 3200, 4 + 1 layers, kl 10); ``cpu`` a narrow ResNet-style CNN
# and a small transformer trained from scratch on 2 cores; ``debug`` is for tests.
PRESETS = {
    "debug": _preset(
        {
            "image_size": 32,
            "backbone_widths": (4, 8, 8, 16),
            "backbone_blocks": (1, 1, 1, 1),
            "backbone_norm": "group",
            "dim": 16,
            "heads": 2,
            "ff_dim": 32,
            "encoder_layers": 1,
            "decoder_layers": 1,
            "latent_dim": 4,
            "vae_encoder_layers": 1,
            "action_horizon": 2,
        }
    ),
    "cpu": _preset(
        {
            "backbone_widths": (16, 32, 64, 128),
            "backbone_blocks": (1, 1, 1, 1),
            "backbone_norm": "group",  # from scratch, small batches: group norm (batch statistics would drift)
            # ResNet's own stride 32 (its max-pool): 4 x 4 tokens per camera at 128 x 128. Without it (8 x 8 tokens)
            # a step cost 2.7x as much (2.20 against 0.81 s, benchmarks/step_cost.py), over two hours a training here
            "token_xyz": True,  # not in ACT: each token's 3D position (docs/policies.md)
            "dim": 128,
            "heads": 4,
            "ff_dim": 512,
            "encoder_layers": 2,
            "decoder_layers": 1,
            "vae_encoder_layers": 2,
        }
    ),
    "paper": _preset({}),
}

INFERENCE_FIELDS: tuple[str, ...] = ()

# ``paper``: ACT's recipe (lr 1e-5, batch 8); ``cpu``: from scratch, a higher rate over a shorter schedule.
TRAIN_DEFAULTS: dict[str, TrainDefaults] = {
    "debug": TrainDefaults(lr=1e-3, batch_size=4, steps=4),
    "cpu": TrainDefaults(lr=3e-4, batch_size=32, steps=6000),
    "paper": TrainDefaults(lr=1e-5, batch_size=8, steps=100_000, warmup_steps=0),
}
