"""The π0-style vision-language-action policy, with BiRoAD on its suffix.

Black et al., "π0: A Vision-Language-Action Flow Model for General Robot Control" (2024); openpi's ``pi0.py``;
BiRoAD paper §4.3. Architecture::

    prefix   camera images (B, ncam, 3, H, W) --ViT--> image tokens (B, ncam * P, W)
             instruction --words--> tokens (B, L, W)                   bidirectional among themselves
    suffix   state token: proprio history (B, nhist, 2, 8) -> (B, 1, We)      sees the prefix
             K action tokens: noisy keyposes (B, K, 2 * 10) -> (B, K, We),    see the prefix, the state and
               mixed with the flow time's sine embedding by an MLP             each other
    one transformer, two experts: the prefix through the VLM's weights (width W), the suffix through the action
      expert's (width We); they attend together in every layer (block-causal mask, the prefix never sees the
      suffix, so its keys and values are computed once per observation and cached)
      [BiRoAD after the layers ``biroad_layers``: each action token -> per-arm latents (2, C) -> BiRoAD -> a
       zero-initialised projection back, added to the token]
    head     each action token -> per-arm latents (B, K, 2, C) [-> BiRoAD] -> one arm-shared linear -> (B, K, 2, 10)

Per arm, an action is [normalised xyz (3), the 6D rotation (6), gripper (1: +1 open, -1 closed)]: the flow actor's
representation, continuous (a quaternion's double cover is not) and already in [-1, 1]; the arms are flattened
only at the action tokens' input projection (π0's action vector). Flow matching as π0: x_t = t noise + (1 - t) a
with t ~ Beta(1.5, 1) * 0.999 + 0.001, the model predicts noise - a, mean squared error; ``flow_steps`` Euler steps
from t = 1 at inference; the gripper is open where its value is above 0.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from biroad.nn import BiRoAD, PairedMLP, load_weights
from biroad.policies.base import Policy, register_policy
from biroad.policies.common.actions import ARM_ACTION, GRIP, POS, ROT, WorkspaceBounds, decode_actions, encode_keyposes
from biroad.policies.common.geometry import depth_to_pcd
from biroad.policies.common.text import Tokenizer, build_vocab, words
from biroad.policies.pi0.configuration import INFERENCE_FIELDS, PRESETS, TRAIN_DEFAULTS, Pi0Config
from biroad.policies.pi0.layers import ExpertSize, MixtureTransformer, PatchViT, block_mask, posemb_sincos

PRETRAINED_PARTS = ("vit", "embed", "transformer")  # what a pretrained file holds: PaliGemma and the action expert


class Pi0(WorkspaceBounds, Policy):
    """See the module docstring."""

    def __init__(self, config: Pi0Config) -> None:
        super().__init__(config)
        cfg = config
        w, we, c = cfg.width, cfg.expert_width, cfg.arm_width
        self.vit = PatchViT(
            image_size=cfg.vit_image_size,
            patch=cfg.patch_size,
            width=cfg.vit_width,
            depth=cfg.vit_depth,
            heads=cfg.vit_heads,
            mlp_dim=cfg.vit_mlp_dim,
            out_dim=w,
            stem=cfg.vit_stem,
        )
        # each patch's world xyz (normalised), embedded: a 3D cue π0 does not have (``patch_xyz``)
        self.patch_xyz = nn.Sequential(nn.Linear(3, w), nn.GELU(), nn.Linear(w, w)) if cfg.patch_xyz else None
        if cfg.position_anchor:  # the head points at a patch or a proprio point (``position_anchor``)
            self.anchor_q = nn.Linear(c, c)
            self.anchor_k = nn.Linear(w, c)
            self.anchor_proprio = nn.Linear(ARM_ACTION, w)  # a proprio point's features, as a candidate
        vocab = build_vocab(cfg.instructions or ("",))
        if cfg.vocab_size is not None and cfg.vocab_size < len(vocab):
            raise ValueError(f"vocab_size {cfg.vocab_size} is smaller than the instructions' {len(vocab)} words")
        longest = max([len(words(s)) for s in cfg.instructions] + [1])
        self.tokenizer = Tokenizer(vocab, min(longest, cfg.max_text_len))
        self.embed = nn.Embedding(cfg.vocab_size or len(vocab), w)
        nn.init.normal_(self.embed.weight, std=1 / math.sqrt(w))  # times sqrt(width) in use, as Gemma's
        self.transformer = MixtureTransformer(
            (ExpertSize(w, cfg.mlp_dim), ExpertSize(we, cfg.expert_mlp_dim)),
            depth=cfg.depth,
            heads=cfg.heads,
            kv_heads=cfg.kv_heads,
            head_dim=cfg.head_dim,
        )
        self.state_proj = nn.Linear(cfg.nhist * 2 * ARM_ACTION, we)
        self.action_in = nn.Linear(2 * ARM_ACTION, we)
        self.action_time_in = nn.Linear(2 * we, we)
        self.action_time_out = nn.Linear(we, we)
        self.arm_split = nn.Linear(we, 2 * c)  # the head's per-arm latents
        self.action_out = nn.Linear(c, ARM_ACTION)  # one head, shared by both arms

        def mix() -> nn.Module:
            if cfg.biroad == "paired_mlp":
                return PairedMLP(c, hidden_dim=cfg.biroad_hidden_dim)
            return BiRoAD(c, hidden_dim=cfg.biroad_hidden_dim)

        self.head_biroad = mix() if cfg.biroad and cfg.biroad_head else None
        self.suffix_split, self.suffix_biroad, self.suffix_merge = nn.ModuleDict(), nn.ModuleDict(), nn.ModuleDict()
        for layer in cfg.suffix_layers:
            key = str(layer)
            self.suffix_split[key] = nn.Linear(we, 2 * c)
            self.suffix_biroad[key] = mix()
            self.suffix_merge[key] = nn.Linear(2 * c, we)
            nn.init.zeros_(self.suffix_merge[key].weight)  # a fresh model computes what the plain one does
            nn.init.zeros_(self.suffix_merge[key].bias)

        self.init_workspace()

    # -- normalisation -----------------------------------------------------------------------------

    def load_pretrained(self) -> None:
        """The VLM and the action expert from ``config.pretrained`` (a safetensors file of the parts
        ``vit``, ``embed``, ``transformer`` in this model's names), loaded strictly; the trainer calls it when a
        run starts. Nothing is downloaded."""
        if self.config.pretrained:
            load_weights(nn.ModuleDict({p: getattr(self, p) for p in PRETRAINED_PARTS}), self.config.pretrained)

    def _encode_keyposes(self, keyposes: torch.Tensor) -> torch.Tensor:
        """Keyposes ``(..., 2, 8)`` -> actions ``(..., 2, 10)`` in the flow's space."""
        return encode_keyposes(keyposes, self.pos_min, self.pos_max)

    def _decode_actions(self, actions: torch.Tensor) -> torch.Tensor:
        """Actions ``(..., 2, 10)`` -> keyposes ``(..., 2, 8)``."""
        return decode_actions(actions, self.pos_min, self.pos_max)

    # -- the prefix (once per observation) ------------------------------------------------------------

    def encode(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        """The prefix's tokens and mask, its keys and values in every layer, and the state: what every
        denoising step reuses."""
        self.check_fitted()
        cfg = self.config
        rgb = obs["rgb"]
        if rgb.dim() != 5 or rgb.shape[1] != len(cfg.cameras):
            raise ValueError(
                f"expected rgb of shape (B, {len(cfg.cameras)}, 3, H, W) for cameras {cfg.cameras}, "
                f"got {tuple(rgb.shape)}"
            )
        b, n = rgb.shape[:2]
        images = rgb.flatten(0, 1).float() / 127.5 - 1.0  # [-1, 1], as SigLIP's
        size = cfg.vit_image_size
        if images.shape[-2:] != (size, size):
            images = F.interpolate(images, size=(size, size), mode="bilinear", antialias=True)
        image_tokens = self.vit(images).unflatten(0, (b, n)).flatten(1, 2)  # (B, ncam * P, W)
        xyz = self._patch_points(obs) if cfg.patch_xyz or cfg.position_anchor else None  # (B, ncam * P, 3)
        if self.patch_xyz is not None:
            image_tokens = image_tokens + self.patch_xyz(xyz)
        ids, pad = self.tokenizer(list(obs["instruction"]), device=rgb.device)
        text_tokens = self.embed(ids) * math.sqrt(cfg.width)  # (B, L, W)
        prefix = torch.cat([image_tokens, text_tokens], dim=1)
        valid = torch.cat([torch.ones(image_tokens.shape[:2], dtype=torch.bool, device=rgb.device), ~pad], dim=1)
        mask = block_mask(valid, torch.zeros_like(valid, dtype=torch.long))  # bidirectional
        positions = valid.long().cumsum(1) - 1
        prefix_out, _, cache = self.transformer(prefix, None, mask, positions)
        proprio = self._encode_keyposes(obs["proprio"].float()[:, -cfg.nhist :])  # (B, nhist, 2, 10)
        enc = {"prefix": prefix, "valid": valid, "cache": cache, "state": self.state_proj(proprio.flatten(1))}
        if cfg.position_anchor:  # candidates: every patch (its features after the VLM) and every proprio point
            points = proprio.flatten(1, 2)  # (B, 2 nhist, 10)
            feats = torch.cat([prefix_out[:, : xyz.shape[1]], self.anchor_proprio(points)], dim=1)
            enc["anchor_keys"] = self.anchor_k(feats)  # (B, S, C)
            enc["anchor_xyz"] = torch.cat([xyz, points[..., POS]], dim=1)  # (B, S, 3), normalised
        return enc

    def _patch_points(self, obs: Mapping[str, Any]) -> torch.Tensor:
        """The world point at each patch's centre ``(B, ncam * P, 3)`` in the normaliser's coordinates (from depth;
        clamped 10 cm beyond the workspace), in the order of the image tokens."""
        cfg = self.config
        stride = cfg.image_size // (cfg.vit_image_size // cfg.patch_size)  # the store's pixels per patch
        xyz = depth_to_pcd(obs["depth"].float(), obs["intrinsics"].float(), obs["extrinsics"].float(), stride)
        xyz = xyz.permute(0, 1, 3, 4, 2).flatten(1, 3)  # (B, ncam * P, 3), row-major like the patches
        xyz = torch.maximum(torch.minimum(xyz, self.pos_max + 0.1), self.pos_min - 0.1)
        return 2.0 * (xyz - self.pos_min) / (self.pos_max - self.pos_min) - 1.0

    # -- the suffix (once per denoising step) -----------------------------------------------------------

    def _suffix_tokens(self, enc: Mapping[str, Any], x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """The state token and the action tokens ``(B, 1 + K, We)`` for noisy actions ``x`` ``(B, K, 2, 10)``."""
        actions = self.action_in(x.flatten(2))  # (B, K, We): both arms' actions, one token per keypose
        time = posemb_sincos(t, actions.shape[-1])[:, None].expand_as(actions)
        actions = self.action_time_out(F.silu(self.action_time_in(torch.cat([actions, time], dim=-1))))
        return torch.cat([enc["state"][:, None], actions], dim=1)

    def _after_layer(self, layer: int, suffix: torch.Tensor) -> torch.Tensor:
        """BiRoAD on the per-arm latents of the action tokens after ``layer``, merged back as a residual."""
        key = str(layer)
        if key not in self.suffix_biroad:
            return suffix
        actions = suffix[:, 1:]  # (B, K, We)
        arms = self.suffix_split[key](actions).unflatten(-1, (2, -1))  # (B, K, 2, C)
        merged = self.suffix_merge[key](self.suffix_biroad[key](arms).flatten(-2))  # (B, K, We)
        return torch.cat([suffix[:, :1], actions + merged], dim=1)

    def _sequence(self, enc: Mapping[str, Any], k: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The attention mask ``(B, S, S)`` and positions ``(B, S)`` of [prefix ‖ state ‖ K actions]: the prefix
        is one bidirectional block, the state a block that sees it, the actions a block that sees all."""
        valid_prefix = enc["valid"]
        b, sp = valid_prefix.shape
        valid = torch.cat([valid_prefix, valid_prefix.new_ones(b, 1 + k)], dim=1)
        starts = torch.tensor([1] + [2] * k, device=valid.device)
        blocks = torch.cat([torch.zeros(sp, dtype=torch.long, device=valid.device), starts])
        return block_mask(valid, blocks), valid.long().cumsum(1) - 1

    def velocity(
        self, enc: Mapping[str, Any], x: torch.Tensor, t: torch.Tensor, *, cached: bool = True
    ) -> torch.Tensor:
        """The flow's prediction ``(B, K, 2, 10)`` (noise - action) at noisy actions ``x`` and times ``t`` ``(B,)``.
        The suffix attends to the prefix's cached keys and values; ``cached=False`` runs the prefix through the
        transformer again beside the suffix (one big forward pass): the same numbers, to rounding."""
        suffix = self._suffix_tokens(enc, x, t)
        mask, positions = self._sequence(enc, x.shape[1])
        sp = enc["prefix"].shape[1]
        if cached:
            stream = self.transformer(
                None, suffix, mask[:, sp:], positions[:, sp:], cache=enc["cache"], after_layer=self._after_layer
            )
        else:
            stream = self.transformer(enc["prefix"], suffix, mask, positions, after_layer=self._after_layer)
        out = stream[1]
        arms = self.arm_split(out[:, 1:]).unflatten(-1, (2, -1))  # (B, K, 2, C): the head's per-arm latents
        if self.head_biroad is not None:
            arms = self.head_biroad(arms)
        v = self.action_out(arms)  # (B, K, 2, 10)
        if self.config.position_anchor:
            v = torch.cat([self._anchored_velocity(arms, v[..., POS], x[..., POS], t, enc), v[..., 3:]], dim=-1)
        return v

    def _anchored_velocity(
        self, arms: torch.Tensor, offset: torch.Tensor, x_pos: torch.Tensor, t: torch.Tensor, enc: Mapping[str, Any]
    ) -> torch.Tensor:
        """Position by pointing (not in π0; the flow actor's ``position_anchor``): each arm's clean position is the
        attention-weighted mean of the candidates' xyz plus the head's offset, returned as the velocity that
        leads there, ``(x_t - x̂) / t`` (t floored at 0.05), all in normalised coordinates."""
        q = self.anchor_q(arms).flatten(1, 2)  # (B, K * 2, C)
        logits = q @ enc["anchor_keys"].transpose(1, 2) / math.sqrt(q.shape[-1])  # (B, K * 2, S)
        anchor = (logits.softmax(-1) @ enc["anchor_xyz"]).unflatten(1, arms.shape[1:3])  # (B, K, 2, 3)
        clean = anchor + offset
        return (x_pos - clean) / t.clamp(min=0.05)[:, None, None, None]

    # -- the contract ------------------------------------------------------------------------------------

    def _time(self, b: int, gen: torch.Generator | None, device: torch.device) -> torch.Tensor:
        """Flow times ``(B,)``, Beta(a, b) * 0.999 + 0.001 (π0: a = 1.5, b = 1), drawn from ``gen``."""
        a, b_ = self.config.time_beta
        u = torch.rand(b, generator=gen, device=device)
        if b_ == 1.0:  # the inverse of the CDF t^a
            t = u ** (1.0 / a)
        elif a == 1.0:
            t = 1.0 - (1.0 - u) ** (1.0 / b_)
        else:  # no closed-form inverse: the global generator (saved with every training checkpoint)
            t = torch.distributions.Beta(a, b_).sample((b,)).to(device)
        return t * 0.999 + 0.001

    def _loss(self, batch: Mapping[str, Any], enc: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        a = self.target_actions(batch, self.config.action_horizon)  # (B, K, 2, 10): the next K keyposes
        gen = batch.get("generator")
        noise = torch.randn(a.shape, generator=gen, device=a.device, dtype=a.dtype)
        t = self._time(a.shape[0], gen, a.device)
        x_t = t[:, None, None, None] * noise + (1 - t[:, None, None, None]) * a
        err = (self.velocity(enc, x_t, t) - (noise - a)).square()  # (B, K, 2, 10)
        info = {
            "loss/pos": err[..., POS].mean().item(),
            "loss/rot": err[..., ROT].mean().item(),
            "loss/gripper": err[..., GRIP].mean().item(),
        }
        return err.mean(), info

    def _sample(
        self, obs: Mapping[str, Any], enc: Mapping[str, Any], generator: torch.Generator | None, *, cached: bool = True
    ) -> torch.Tensor:
        cfg = self.config
        b, device = obs["rgb"].shape[0], obs["rgb"].device
        x = torch.randn((b, cfg.action_horizon, 2, ARM_ACTION), generator=generator, device=device) * cfg.flow_noise
        dt = -1.0 / cfg.flow_steps
        for i in range(cfg.flow_steps):  # from t = 1 (noise) to t = 0 (the action)
            t = torch.full((b,), 1.0 + i * dt, device=device)
            x = x + dt * self.velocity(enc, x, t, cached=cached)
        return self._decode_actions(x)  # (B, K, 2, 8)

    def compute_loss(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        return self._loss(batch, self.encode(batch))

    @torch.no_grad()
    def predict(self, obs: Mapping[str, Any], generator: torch.Generator | None = None) -> torch.Tensor:
        """The next ``action_horizon`` keyposes ``(B, K, 2, 8)``, the prefix encoded once for every Euler step."""
        return self._sample(obs, self.encode(obs), generator)

    @torch.no_grad()
    def loss_and_predict(
        self, batch: Mapping[str, Any], generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, dict[str, float], torch.Tensor]:
        """As ``compute_loss`` then ``predict``, with the prefix encoded once."""
        enc = self.encode(batch)
        loss, info = self._loss(batch, enc)
        return loss, info, self._sample(batch, enc, generator)


register_policy(
    "pi0",
    config=Pi0Config,
    presets=PRESETS,
    display_name="π0",
    train_defaults=TRAIN_DEFAULTS,
    inference_fields=INFERENCE_FIELDS,
)(Pi0)

__all__ = ["Pi0", "Pi0Config"]
