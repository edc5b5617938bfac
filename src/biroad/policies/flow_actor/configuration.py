"""Configuration and presets of the 3D flow-matching actor (3DFA-style)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from biroad.constants import DEFAULT_CAMERAS, DEFAULT_IMAGE_SIZE, DEFAULT_NHIST
from biroad.policies.base import TrainDefaults

# BiRoAD stages, named as in the paper's released implementation, and the paper's placements.
STAGES: tuple[str, ...] = ("post_lang", "pre_self_attn", "post_self_attn", "position_head", "rotation_head")
PLACEMENTS: dict[str, tuple[str, ...]] = {
    "early": ("post_lang", "pre_self_attn"),
    "middle": ("post_self_attn",),
    "late": ("position_head", "rotation_head"),
    "middle_late": ("post_self_attn", "position_head", "rotation_head"),
    "full": STAGES,
}
BIROAD_VARIANTS = (None, "biroad", "paired_mlp")  # none, the module, the param-matched ablation
BIROAD_MODES = ("residual", "direct")  # f + delta f, or delta f alone (the paper's direct ablation)


@dataclass(frozen=True)
class FlowActorConfig:
    """Every field of the architecture; saved with each checkpoint and used to rebuild it."""

    # observation interface
    cameras: tuple[str, ...] = DEFAULT_CAMERAS  # the cameras the policy reads (data order)
    image_size: int = DEFAULT_IMAGE_SIZE  # input images are image_size x image_size (PerAct2 / 3DFA: 128)
    nhist: int = DEFAULT_NHIST  # proprioception history (3DFA: 3)
    instructions: tuple[str, ...] = ()  # the instructions the vocabulary is built from (set by training)

    # sizes
    embedding_dim: int = 120  # C (3DFA PerAct2: 120)
    num_heads: int = 8  # attention heads (3DFA: 8)
    backbone_channels: tuple[int, ...] = (64, 120)  # scratch CNN widths: the stem's, then one per stride-2 stage
    backbone_stem: int = 4  # the stem patchifies by this stride (16 x 16 tokens per 128 x 128 camera)
    backbone_weights: str | None = None  # a local safetensors file with the CNN's weights (pretrained elsewhere)
    image_downsample: int = 1  # average-pool the images first (a cheaper, coarser variant)
    num_lang_layers: int = 1  # self-attention over the instruction tokens
    num_proprio_layers: int = 1  # proprio tokens attend to the scene
    num_cross_layers: int = 2  # trajectory -> scene cross-attention (3DFA: 2)
    num_shared_layers: int = 4  # self-attention over [trajectory || sampled scene] (3DFA: 4)
    num_head_layers: int = 2  # per branch (position, rotation) (3DFA: 2)
    ff_mult: float = 1.0  # feed-forward width / C (3DFA: 1, 4 in the language layer)
    dropout: float = 0.1  # attention and feed-forward dropout (3DFA: 0.1)
    num_scene_samples: int = 128  # scene tokens kept for self-attention (farthest-point sampling)
    scene_abs_pos: bool = True  # add an embedding of each scene token's absolute xyz to its features
    workspace_margin: float = 0.1  # m beyond the training data's bounds where positions are clamped
    # position by pointing (not in 3DFA): the position branch attends over the scene and proprio tokens, and
    # the clean position is the attention-weighted mean of their xyz plus a learned offset (see modeling)
    position_anchor: bool = False
    # the trajectory tokens' scene cross-attention also sees the proprioception tokens (at their xyz), so each
    # arm's slot can read its own arm's pose from a token near it (as 3DFA's gripper context); off: the
    # proprioception reaches the trajectory only as one global condition (and as position anchors)
    proprio_context: bool = False

    # flow matching
    flow_steps: int = 5  # Euler steps at inference (3DFA: 5)
    # scale of the noise the flow starts from at inference (1: its training prior, as 3DFA; 0: from the prior's
    # mean, so a prediction no longer depends on the noise). Like flow_steps, evaluation may change it
    # (``biroad eval --set flow_noise=0``); training does not use it
    flow_noise: float = 1.0
    pos_loss_weight: float = 30.0  # 30 L1(pos) + 10 L1(rot6d) + BCE(gripper), as 3DFA
    rot_loss_weight: float = 10.0
    gripper_loss_weight: float = 1.0

    # BiRoAD
    biroad: str | None = None  # None, "biroad" or "paired_mlp" (the param-matched ablation)
    biroad_placement: str = "full"  # early | middle | late | middle_late | full
    biroad_mode: str = "residual"  # residual | direct
    biroad_shared: bool = True  # one module for all stages (as the paper's release) or one per stage
    biroad_hidden_dim: int | None = None  # hidden width of phi_S, phi_A (default C)
    biroad_antisym_bias: bool = False  # the release's biased W_A (breaks exact antisymmetry)

    def __post_init__(self) -> None:
        if self.biroad not in BIROAD_VARIANTS:
            raise ValueError(f"biroad must be one of {BIROAD_VARIANTS}, got {self.biroad!r}")
        if self.biroad_placement not in PLACEMENTS:
            raise ValueError(f"biroad_placement must be one of {sorted(PLACEMENTS)}, got {self.biroad_placement!r}")
        if self.biroad_mode not in BIROAD_MODES:
            raise ValueError(f"biroad_mode must be one of {BIROAD_MODES}, got {self.biroad_mode!r}")
        if self.embedding_dim % self.num_heads:
            raise ValueError(f"embedding_dim {self.embedding_dim} must be divisible by num_heads {self.num_heads}")
        if self.embedding_dim // self.num_heads < 6:
            raise ValueError("each attention head needs at least 6 dims for the 3D rotary encoding")
        if isinstance(self.flow_steps, bool) or not isinstance(self.flow_steps, int) or self.flow_steps < 1:
            raise ValueError(f"flow_steps must be a whole number of at least 1, got {self.flow_steps!r}")
        if not self.flow_noise >= 0:
            raise ValueError(f"flow_noise must be 0 or more (1 is the training prior), got {self.flow_noise}")
        if self.image_size % self.token_stride:
            raise ValueError(f"image_size {self.image_size} must be divisible by the token stride {self.token_stride}")

    @property
    def token_stride(self) -> int:
        """Pixels per scene token along each image axis."""
        return self.image_downsample * self.backbone_stem * 2 ** (len(self.backbone_channels) - 1)

    @property
    def stages(self) -> tuple[str, ...]:
        """The BiRoAD stages in use (empty without BiRoAD)."""
        return PLACEMENTS[self.biroad_placement] if self.biroad else ()

    def label_parts(self) -> tuple[str, ...]:
        """The variant's part of the method's name: ("BiRoAD (late, direct)",), ("Param.-matched MLP (full)",)."""
        if not self.biroad:
            return ()
        name = "BiRoAD" if self.biroad == "biroad" else "Param.-matched MLP"
        details = [
            d
            for d in (
                self.biroad_placement if self.biroad_placement != "full" else "",
                "direct" if self.biroad_mode == "direct" else "",
                "per stage" if not self.biroad_shared else "",
                "release bias" if self.biroad_antisym_bias else "",
            )
            if d
        ]
        if details:
            return (f"{name} ({', '.join(details)})",)
        return (name + (" (full)" if self.biroad == "paired_mlp" else ""),)

    def replace(self, **changes: Any) -> FlowActorConfig:
        return dataclasses.replace(self, **changes)


def _preset(base: dict[str, Any]):
    def make(**overrides: Any) -> FlowActorConfig:
        return FlowActorConfig(**{**base, **overrides})

    return make


# Named presets. ``paper`` is 3DFA's PerAct2 setting (train with lr 1e-4, global batch 256, 500k steps);
# ``cpu`` is sized to train on a 2-core machine within the hour (and points at positions and predicts from the
# flow's mean noise, which 3DFA does not: see ``position_anchor`` and ``flow_noise``); ``debug`` is for tests.
PRESETS = {
    "debug": _preset(
        {
            "embedding_dim": 24,
            "num_heads": 2,
            "backbone_channels": (8, 16),
            "num_cross_layers": 1,
            "num_shared_layers": 1,
            "num_head_layers": 1,
            "num_scene_samples": 16,
            "dropout": 0.0,
            "flow_steps": 2,
        }
    ),
    "cpu": _preset(
        {
            "embedding_dim": 60,
            "num_heads": 5,
            "backbone_channels": (32, 60),
            "num_cross_layers": 2,
            "num_shared_layers": 2,
            "num_head_layers": 1,
            "num_scene_samples": 48,
            "dropout": 0.0,
            "position_anchor": True,  # a small model regresses points slowly; pointing at one is quick to learn
            "flow_noise": 0.0,  # a prediction that does not depend on the noise (measured: docs/policies.md)
        }
    ),
    "paper": _preset({}),
}

# Fields that change only how a trained policy predicts, not its weights: ``biroad eval --set`` may change them.
INFERENCE_FIELDS: tuple[str, ...] = ("flow_steps", "flow_noise")

# Training settings that go with each preset (used by ``biroad train`` unless given).
TRAIN_DEFAULTS: dict[str, TrainDefaults] = {
    "debug": TrainDefaults(lr=1e-3, batch_size=4, steps=4),
    "cpu": TrainDefaults(lr=5e-4, batch_size=32, steps=6000),
    "paper": TrainDefaults(lr=1e-4, batch_size=256, steps=500_000),
}
