"""Configuration and presets of the π0-style vision-language-action policy."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from biroad.constants import DEFAULT_CAMERAS, DEFAULT_IMAGE_SIZE, DEFAULT_NHIST
from biroad.policies.base import TrainDefaults

BIROAD_VARIANTS = (None, "biroad", "paired_mlp")  # none, the module, the param-matched ablation


@dataclass(frozen=True)
class Pi0Config:
    """Every field of the architecture; saved with each checkpoint and used to rebuild it."""

    # observation interface
    cameras: tuple[str, ...] = DEFAULT_CAMERAS  # the cameras the policy reads (data order)
    image_size: int = DEFAULT_IMAGE_SIZE  # the cameras' images, as the store holds them
    resize_to: int | None = 224  # the ViT's input size (π0: 224); None: the images as they are
    nhist: int = DEFAULT_NHIST  # proprioception history in the state token
    instructions: tuple[str, ...] = ()  # the instructions the vocabulary is built from (set by training)
    action_horizon: int = 1  # K: action tokens, the next K keyposes (π0: 50 actions; a keypose policy needs few)

    # vision: a ViT patchifier (paper: SigLIP So400m/14)
    patch_size: int = 16  # pixels per patch side
    vit_stem: str = "patch"  # "patch": one linear patchifier (SigLIP's); "conv": stride-2 convolutions (from scratch)
    # add an embedding of each patch's world position (from depth, at the patch centre) to its token; π0 reads
    # RGB alone (False), a from-scratch model on a few hundred episodes may need it (docs/policies.md)
    patch_xyz: bool = False
    # position by pointing (not in π0; the flow actor's ``position_anchor``): each arm's position is an attention-
    # weighted mean of the patches' and the proprio points' xyz plus an offset (needs the depth; docs/policies.md)
    position_anchor: bool = False
    vit_width: int = 1152
    vit_depth: int = 27
    vit_heads: int = 16
    vit_mlp_dim: int = 4304

    # the VLM, the prefix's expert (paper: Gemma 2B)
    width: int = 2048
    mlp_dim: int = 16_384
    depth: int = 18  # layers, shared by both experts
    heads: int = 8
    kv_heads: int = 1  # grouped-query attention (Gemma 2B: one key/value head)
    head_dim: int = 256
    vocab_size: int | None = 257_152  # None: the words of ``instructions`` (paper: PaliGemma's tokenizer)
    max_text_len: int = 48  # instruction tokens at most (π0: 48)

    # the action expert, the suffix's expert (paper: Gemma 300M)
    expert_width: int = 1024
    expert_mlp_dim: int = 4096

    # per-arm latents: the head splits each action token into (2, arm_dim), one arm-shared linear head maps
    # each arm's latent to its action (the plain model has the same head, so the comparison is fair)
    arm_dim: int | None = None  # default expert_width // 2

    # flow matching (π0): x_t = t noise + (1 - t) action, t ~ Beta(1.5, 1) * 0.999 + 0.001, target noise - action
    flow_steps: int = 10  # Euler steps at inference (π0: 10)
    flow_noise: float = 1.0  # scale of the starting noise at inference (0: its mean); training does not use it
    time_beta: tuple[float, float] = (1.5, 1.0)

    # BiRoAD on the suffix (the paper's two stages): after the expert layers ``biroad_layers`` on the per-arm
    # latents of each action token, merged back by a zero-initialised projection (a fresh model computes what the
    # plain one does), and on the head's per-arm latents (``biroad_head``)
    biroad: str | None = None  # None, "biroad" or "paired_mlp"
    biroad_layers: tuple[int, ...] | None = None  # expert layers (0-based); None: the last one, after the fusion
    biroad_head: bool = True
    biroad_hidden_dim: int | None = None  # hidden width of phi_S, phi_A (default arm_dim)

    # the paper preset's pretrained weights: a local safetensors file (never downloaded; see docs/policies.md)
    pretrained: str | None = None

    def __post_init__(self) -> None:
        if self.biroad not in BIROAD_VARIANTS:
            raise ValueError(f"biroad must be one of {BIROAD_VARIANTS}, got {self.biroad!r}")
        if self.vit_image_size % self.patch_size:
            raise ValueError(
                f"the ViT's input size {self.vit_image_size} must be divisible by patch_size {self.patch_size}"
            )
        if self.heads % self.kv_heads:
            raise ValueError(f"heads ({self.heads}) must be a multiple of kv_heads ({self.kv_heads})")
        if self.head_dim % 2:
            raise ValueError(f"head_dim must be even for the rotary encoding, got {self.head_dim}")
        if isinstance(self.action_horizon, bool) or not isinstance(self.action_horizon, int) or self.action_horizon < 1:
            raise ValueError(
                f"action_horizon is a number of keyposes, a whole number >= 1, got {self.action_horizon!r}"
            )
        if isinstance(self.flow_steps, bool) or not isinstance(self.flow_steps, int) or self.flow_steps < 1:
            raise ValueError(f"flow_steps must be a whole number of at least 1, got {self.flow_steps!r}")
        if not self.flow_noise >= 0:
            raise ValueError(f"flow_noise must be 0 or more (1 is the training prior), got {self.flow_noise}")
        bad = [i for i in self.biroad_layers or () if not 0 <= i < self.depth]
        if bad:
            raise ValueError(
                f"biroad_layers {bad} are not layers of a {self.depth}-layer expert (0 to {self.depth - 1})"
            )

    @property
    def vit_image_size(self) -> int:
        return self.resize_to or self.image_size

    @property
    def arm_width(self) -> int:
        return self.arm_dim or self.expert_width // 2

    @property
    def suffix_layers(self) -> tuple[int, ...]:
        """The expert layers after which BiRoAD runs on the suffix hidden states (empty without BiRoAD)."""
        if not self.biroad:
            return ()
        return (self.depth - 1,) if self.biroad_layers is None else tuple(self.biroad_layers)

    def label_name(self) -> str:
        """The policy's name in tables: "π0" with pretrained weights, else "π0-arch. (from scratch)"."""
        return "π0" if self.pretrained else "π0-arch. (from scratch)"

    def label_parts(self) -> tuple[str, ...]:
        """The variant's part of the method's name: ("BiRoAD",), ("BiRoAD (layers 1, 3; no head)",), ..."""
        if not self.biroad:
            return ()
        name = "BiRoAD" if self.biroad == "biroad" else "Param.-matched MLP"
        details = []
        if self.biroad_layers is not None:
            details.append("layers " + ", ".join(map(str, self.biroad_layers)) if self.biroad_layers else "no layers")
        if not self.biroad_head:
            details.append("no head")
        return (name + (f" ({'; '.join(details)})" if details else ""),)

    def replace(self, **changes: Any) -> Pi0Config:
        return dataclasses.replace(self, **changes)


def _preset(base: dict[str, Any]):
    def make(**overrides: Any) -> Pi0Config:
        return Pi0Config(**{**base, **overrides})

    return make


# Named presets. ``paper`` is π0's architecture (PaliGemma: SigLIP So400m/14 at 224 + Gemma 2B; a Gemma 300M action
# expert); its weights come from a local file (``pretrained``). ``cpu`` is the same architecture, small, trained
# from scratch on a 2-core machine (tables call it "π0-arch. (from scratch)"); ``debug`` is for tests.
PRESETS = {
    "debug": _preset(
        {
            "image_size": 32,
            "resize_to": None,
            "patch_size": 16,
            "vit_width": 16,
            "vit_depth": 1,
            "vit_heads": 2,
            "vit_mlp_dim": 32,
            "width": 32,
            "mlp_dim": 64,
            "depth": 2,
            "heads": 2,
            "kv_heads": 1,
            "head_dim": 16,
            "vocab_size": None,
            "max_text_len": 16,
            "expert_width": 24,
            "expert_mlp_dim": 48,
            "flow_steps": 3,
        }
    ),
    "cpu": _preset(
        {
            "resize_to": None,
            "patch_size": 16,
            "vit_stem": "conv",  # a ViT from scratch learns patches slowly; convolutions see locally at once
            "vit_width": 128,
            "vit_depth": 1,
            "vit_heads": 4,
            "vit_mlp_dim": 256,
            "width": 128,
            "mlp_dim": 256,
            "depth": 3,
            "heads": 4,
            "kv_heads": 4,
            "head_dim": 32,
            "vocab_size": None,
            "max_text_len": 16,
            "expert_width": 64,
            "expert_mlp_dim": 128,
            "patch_xyz": True,  # not in π0: each patch's 3D position (docs/policies.md)
            "position_anchor": True,  # not in π0: position by pointing, as the flow actor's cpu preset
            "flow_noise": 0.0,  # from the prior's mean at inference, as the flow actor's cpu preset
        }
    ),
    "paper": _preset({"patch_size": 14}),
}

# Fields that change only how a trained policy predicts: ``biroad eval --set`` may change them.
INFERENCE_FIELDS: tuple[str, ...] = ("flow_steps", "flow_noise")

# Training settings that go with each preset. ``paper`` is π0's fine-tuning recipe (openpi: lr 2.5e-5, batch 32,
# EMA 0.99, 1k warm-up); ``cpu`` trains from scratch.
TRAIN_DEFAULTS: dict[str, TrainDefaults] = {
    "debug": TrainDefaults(lr=1e-3, batch_size=4, steps=4),
    "cpu": TrainDefaults(lr=1e-3, batch_size=32, steps=6000),
    "paper": TrainDefaults(lr=2.5e-5, batch_size=32, steps=30_000, warmup_steps=1000, ema_decay=0.99),
}
