"""The 3D flow-matching actor (3DFA-style), with BiRoAD insertion points.

Gkanatsios et al., "3D FlowMatch Actor" (2025); BiRoAD paper §4.3. Architecture::

    RGB (B, ncam, 3, H, W) --CNN--> scene tokens (B, S, C), positions from the point cloud (B, S, 3)
    instruction --words--> language tokens (B, L, C) (learned embeddings + self-attention)
    proprio history (B, nhist, 2, 8) --> tokens (B, 2 nhist, C) --cross-attn to scene--> cond (B, C)
    encoded once per observation; then, for every denoising step, only the head runs:

    noisy keypose (B, 2, 9) [normalised xyz, 6D rotation] --> trajectory tokens (B, 2, C) + arm embedding
      language attention                      [BiRoAD post_lang]
      scene cross-attention (3D rotary, adaLN by time + proprio)        [BiRoAD pre_self_attn]
      self-attention over [trajectory || FPS-sampled scene tokens]      [BiRoAD post_self_attn]
      position branch: self-attention -> trajectory tokens [BiRoAD position_head] -> MLP -> 3 (+ gripper)
        (with ``position_anchor``: the 3 are an offset from a point the tokens attend to, see _anchored_velocity)
      rotation branch: self-attention -> trajectory tokens [BiRoAD rotation_head] -> MLP -> 6

Rectified flow: x_t = t x_1 + (1 - t) x_0 with x_0 ~ N(0, I), t ~ logit-normal; the head predicts the
velocity x_1 - x_0; loss 30 L1(pos) + 10 L1(rot6d) + BCE(gripper); 5 Euler steps at inference.
The arm axis stays explicit: trajectory features are (B, 2, C), BiRoAD sees them as (B, 1, 2, C).
"""

from __future__ import annotations

import contextlib
import itertools
import math
from collections.abc import Iterator, Mapping
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from biroad.nn import BiRoAD, PairedMLP, load_weights
from biroad.policies.base import Policy, register_policy
from biroad.policies.common.attention import AttentionBlock, sinusoidal
from biroad.policies.common.geometry import (
    PerObservationCache,
    depth_to_pcd,
    farthest_point_sampling,
    quat_to_6d,
    sixd_to_quat,
)
from biroad.policies.common.text import Tokenizer, build_vocab, words
from biroad.policies.flow_actor.configuration import (
    INFERENCE_FIELDS,
    PRESETS,
    STAGES,
    TRAIN_DEFAULTS,
    FlowActorConfig,
)

POS, ROT = slice(0, 3), slice(3, 9)


class SceneEncoder(nn.Module):
    """A small CNN trained from scratch: a patchifying stem, then one stride-2 stage per further width.

    With ``backbone_stem = 4`` and two widths, a 128 x 128 image gives 16 x 16 tokens (stride 8, as 3DFA's
    feature maps at this resolution).
    """

    def __init__(self, cfg: FlowActorConfig) -> None:
        super().__init__()
        chans = cfg.backbone_channels

        def norm(c: int) -> nn.Module:
            return nn.GroupNorm(math.gcd(8, c), c)

        layers: list[nn.Module] = [
            nn.Conv2d(3, chans[0], cfg.backbone_stem, stride=cfg.backbone_stem),
            norm(chans[0]),
            nn.GELU(),
            nn.Conv2d(chans[0], chans[0], 3, padding=1),
            norm(chans[0]),
            nn.GELU(),
        ]
        for c_in, c in itertools.pairwise(chans):
            layers += [
                nn.Conv2d(c_in, c, 3, stride=2, padding=1),
                norm(c),
                nn.GELU(),
                nn.Conv2d(c, c, 3, padding=1),
                norm(c),
                nn.GELU(),
            ]
        self.net = nn.Sequential(*layers)
        self.proj = nn.Conv2d(chans[-1], cfg.embedding_dim, 1)
        self.downsample = cfg.image_downsample
        self.camera_embed = nn.Parameter(torch.zeros(len(cfg.cameras), cfg.embedding_dim))

    def forward(self, rgb: torch.Tensor, xyz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``rgb`` (B, ncam, 3, H, W) uint8 and ``xyz`` (B, ncam, 3, h', w'), the point seen at the centre of each
        token's patch (``depth_to_pcd(..., stride=token_stride)``) -> tokens (B, S, C), xyz (B, S, 3)."""
        b, n = rgb.shape[:2]
        x = rgb.flatten(0, 1).float() / 255.0
        x = (x - 0.45) / 0.25
        if self.downsample > 1:
            x = F.avg_pool2d(x, self.downsample)
        feats = self.proj(self.net(x))  # (B*ncam, C, h', w')
        feats = feats.unflatten(0, (b, n)) + self.camera_embed[None, :, :, None, None]
        tokens = feats.permute(0, 1, 3, 4, 2).reshape(b, -1, feats.shape[2])  # (B, ncam*h'*w', C)
        if xyz.shape[-2:] != feats.shape[-2:]:
            raise ValueError(
                f"expected token points (B, ncam, 3, {feats.shape[-2]}, {feats.shape[-1]}), got {tuple(xyz.shape)}"
            )
        xyz = xyz.permute(0, 1, 3, 4, 2).reshape(b, -1, 3)
        return tokens, xyz


class FlowActor(Policy):
    """See the module docstring."""

    def __init__(self, config: FlowActorConfig) -> None:
        super().__init__(config)
        cfg = config
        c = cfg.embedding_dim
        self._fps_cache = PerObservationCache(64)  # training's scene samples per observation (``_scene_samples``)
        self._pointing: dict[str, torch.Tensor] | None = None  # what ``pointing()`` records, while it does
        self.scene = SceneEncoder(cfg)
        # absolute position of each scene token, added to its features, so attention *values* carry
        # where things are (the rotary encoding only shapes *which* tokens are attended)
        self.scene_pos = nn.Sequential(nn.Linear(3, c), nn.GELU(), nn.Linear(c, c)) if cfg.scene_abs_pos else None
        vocab = build_vocab(cfg.instructions or ("",))
        max_len = max([len(words(s)) for s in cfg.instructions] + [1])
        self.tokenizer = Tokenizer(vocab, max_len)
        self.word_embed = nn.Embedding(len(vocab), c)
        self.word_pos = nn.Parameter(torch.zeros(max_len, c))
        self.lang_layers = nn.ModuleList(
            AttentionBlock(c, cfg.num_heads, ff_mult=4.0) for _ in range(cfg.num_lang_layers)
        )

        # proprioception: one token per (history step, arm)
        self.proprio_in = nn.Linear(10, c)
        self.proprio_slot = nn.Parameter(torch.zeros(cfg.nhist, 2, c))
        self.proprio_layers = nn.ModuleList(
            AttentionBlock(c, cfg.num_heads, cross=True, rotary=True) for _ in range(cfg.num_proprio_layers)
        )
        self.proprio_out = nn.Sequential(nn.Linear(cfg.nhist * 2 * c, c), nn.GELU(), nn.Linear(c, c))
        self.time_mlp = nn.Sequential(nn.Linear(c, c), nn.GELU(), nn.Linear(c, c))

        # the action head
        self.traj_in = nn.Linear(9, c)
        self.arm_embed = nn.Parameter(torch.randn(2, c) * 0.02)
        blk = dict(ff_mult=cfg.ff_mult, dropout=cfg.dropout)
        self.traj_lang = AttentionBlock(c, cfg.num_heads, cross=True, **blk)
        self.cross_layers = nn.ModuleList(
            AttentionBlock(c, cfg.num_heads, cross=True, rotary=True, cond_dim=c, **blk)
            for _ in range(cfg.num_cross_layers)
        )
        self.shared_layers = nn.ModuleList(
            AttentionBlock(c, cfg.num_heads, rotary=True, cond_dim=c, **blk) for _ in range(cfg.num_shared_layers)
        )
        self.pos_layers = nn.ModuleList(
            AttentionBlock(c, cfg.num_heads, rotary=True, cond_dim=c, **blk) for _ in range(cfg.num_head_layers)
        )
        self.rot_layers = nn.ModuleList(
            AttentionBlock(c, cfg.num_heads, rotary=True, cond_dim=c, **blk) for _ in range(cfg.num_head_layers)
        )
        self.pos_proj, self.rot_proj = nn.Linear(c, c), nn.Linear(c, c)
        self.pos_out = nn.Sequential(nn.Linear(c, c), nn.GELU(), nn.Linear(c, 3))
        self.rot_out = nn.Sequential(nn.Linear(c, c), nn.GELU(), nn.Linear(c, 6))
        self.grip_out = nn.Sequential(nn.Linear(c, c), nn.GELU(), nn.Linear(c, 1))
        if cfg.position_anchor:
            self.anchor_q, self.anchor_k = nn.Linear(c, c), nn.Linear(c, c)
            self.anchor_norm = nn.LayerNorm(c)

        # BiRoAD on the paired trajectory features (one module shared by all stages, or one each)
        self.biroad = nn.ModuleDict()
        if cfg.biroad:

            def make() -> nn.Module:
                if cfg.biroad == "paired_mlp":
                    return PairedMLP(c, hidden_dim=cfg.biroad_hidden_dim, mode=cfg.biroad_mode)
                return BiRoAD(
                    c, hidden_dim=cfg.biroad_hidden_dim, mode=cfg.biroad_mode, antisym_bias=cfg.biroad_antisym_bias
                )

            if cfg.biroad_shared:
                self.biroad["shared"] = make()
            else:
                for stage in cfg.stages:
                    self.biroad[stage] = make()

        # workspace bounds of positions (set from the training data by fit_normalizer)
        self.register_buffer("pos_min", torch.full((3,), -1.0))
        self.register_buffer("pos_max", torch.full((3,), 1.0))
        self.register_buffer("normalizer_fitted", torch.zeros((), dtype=torch.bool))
        self.stage_calls: list[str] = []  # the stages BiRoAD ran at, in the last forward (for tests)

    def load_pretrained(self) -> None:
        """The CNN's weights from ``config.backbone_weights`` (a local safetensors file), loaded strictly."""
        if self.config.backbone_weights:
            load_weights(self.scene.net, self.config.backbone_weights)

    # -- normalisation ----------------------------------------------------------------------------

    def fit_normalizer(self, stats: Mapping[str, torch.Tensor]) -> None:
        """``stats["pos_min"]``, ``stats["pos_max"]`` (3,): bounds of the training positions."""
        lo, hi = torch.as_tensor(stats["pos_min"]).float(), torch.as_tensor(stats["pos_max"]).float()
        pad = torch.clamp(0.05 * (hi - lo), min=0.02)
        self.pos_min.copy_(lo - pad)
        self.pos_max.copy_(hi + pad)
        self.normalizer_fitted.fill_(True)

    def _norm(self, p: torch.Tensor) -> torch.Tensor:
        return 2.0 * (p - self.pos_min) / (self.pos_max - self.pos_min) - 1.0

    def _unnorm(self, p: torch.Tensor) -> torch.Tensor:
        return (p + 1.0) / 2.0 * (self.pos_max - self.pos_min) + self.pos_min

    def _clamp_xyz(self, xyz: torch.Tensor) -> torch.Tensor:
        m = self.config.workspace_margin
        return torch.maximum(torch.minimum(xyz, self.pos_max + m), self.pos_min - m)

    def _scene_samples(self, scene_xyz: torch.Tensor) -> torch.Tensor:
        """Farthest-point samples ``(B, M)`` of the scene tokens' points. A training keeps each observation's
        (they depend on its points only) and takes them from there when the row comes again, the next epoch:
        the same indices, without the sampling's ``M`` sequential steps (about 4% of a ``cpu`` step)."""
        k = self.config.num_scene_samples
        if not self.training or torch.compiler.is_compiling():
            return farthest_point_sampling(scene_xyz, k)
        return self._fps_cache(lambda xyz: farthest_point_sampling(xyz, k), scene_xyz)

    # -- encoding (once per observation) ---------------------------------------------------------

    def encode(self, obs: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        if not bool(self.normalizer_fitted):
            raise RuntimeError("the policy's workspace normaliser is not set: call fit_normalizer (training does)")
        rgb = obs["rgb"]
        if rgb.shape[1] != len(self.config.cameras) or rgb.shape[-1] != self.config.image_size:
            raise ValueError(
                f"expected rgb of shape (B, {len(self.config.cameras)}, 3, {self.config.image_size}, "
                f"{self.config.image_size}) for cameras {self.config.cameras}, got {tuple(rgb.shape)}"
            )
        stride = self.config.token_stride  # only the points the scene tokens sit at
        pcd = depth_to_pcd(obs["depth"].float(), obs["intrinsics"].float(), obs["extrinsics"].float(), stride)
        scene, scene_xyz = self.scene(rgb, pcd)
        scene_xyz = self._clamp_xyz(scene_xyz)
        if self.scene_pos is not None:
            scene = scene + self.scene_pos(self._norm(scene_xyz))
        ids, pad = self.tokenizer(list(obs["instruction"]), device=rgb.device)
        lang = self.word_embed(ids) + self.word_pos[None, : ids.shape[1]]
        for layer in self.lang_layers:
            lang = layer(lang, key_padding=pad)
        proprio = obs["proprio"].float()  # (B, nhist, 2, 8)
        p_xyz = proprio[..., :3]
        feats = torch.cat([self._norm(p_xyz), quat_to_6d(proprio[..., 3:7]), proprio[..., 7:8]], dim=-1)
        tok = self.proprio_in(feats) + self.proprio_slot  # (B, nhist, 2, C)
        tok, tok_xyz = tok.flatten(1, 2), self._clamp_xyz(p_xyz.flatten(1, 2))
        for layer in self.proprio_layers:
            tok = layer(tok, ctx=scene, pos=tok_xyz, ctx_pos=scene_xyz)
        cond = self.proprio_out(tok.flatten(1))
        fps = self._scene_samples(scene_xyz.detach())  # (B, M)
        gather = fps[..., None]
        enc = {
            "scene": scene,
            "scene_xyz": scene_xyz,
            "fps": torch.gather(scene, 1, gather.expand(-1, -1, scene.shape[-1])),
            "fps_xyz": torch.gather(scene_xyz, 1, gather.expand(-1, -1, 3)),
            "lang": lang,
            "lang_pad": pad,
            "proprio_cond": cond,
        }
        ctx, ctx_xyz = (scene, scene_xyz)
        if self.config.proprio_context:  # the proprioception tokens beside the scene's, at their xyz
            ctx, ctx_xyz = torch.cat([scene, tok], dim=1), torch.cat([scene_xyz, tok_xyz], dim=1)
        # the head's keys and values of its context, once per observation rather than per denoising step
        enc["scene_kv"] = [layer.context(ctx, ctx_xyz) for layer in self.cross_layers]
        if self.config.position_anchor:  # candidate anchors of the position: every scene and proprio token
            enc["anchor_keys"] = self.anchor_k(self.anchor_norm(torch.cat([scene, tok], dim=1)))  # (B, S, C)
            enc["anchor_xyz"] = self._norm(torch.cat([scene_xyz, tok_xyz], dim=1))  # (B, S, 3), normalised
        return enc

    # -- the head (once per denoising step) ------------------------------------------------------

    def _biroad(self, stage: str, traj: torch.Tensor) -> torch.Tensor:
        """Apply BiRoAD to trajectory features (B, 2, C) if ``stage`` is in the placement."""
        if stage not in self.config.stages:
            return traj
        self.stage_calls.append(stage)
        module = self.biroad["shared"] if self.config.biroad_shared else self.biroad[stage]
        return module(traj[:, None])[:, 0]  # (B, 1, 2, C): one trajectory step, two arms

    def head(self, noisy: torch.Tensor, t: torch.Tensor, enc: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """``noisy`` (B, 2, 9), ``t`` (B,) -> velocity and gripper logit (B, 2, 10)."""
        self.stage_calls = []
        c = self.config.embedding_dim
        traj = self.traj_in(noisy) + self.arm_embed  # (B, 2, C)
        traj_xyz = self._clamp_xyz(self._unnorm(noisy[..., POS]))
        cond = self.time_mlp(sinusoidal(t, c)) + enc["proprio_cond"]

        traj = self.traj_lang(traj, ctx=enc["lang"], key_padding=enc["lang_pad"])
        traj = self._biroad("post_lang", traj)
        for layer, kv in zip(self.cross_layers, enc["scene_kv"], strict=True):
            traj = layer(traj, ctx_kv=kv, pos=traj_xyz, cond=cond)
        traj = self._biroad("pre_self_attn", traj)
        seq = torch.cat([traj, enc["fps"]], dim=1)  # [trajectory || sampled scene]
        seq_xyz = torch.cat([traj_xyz, enc["fps_xyz"]], dim=1)
        for layer in self.shared_layers:
            seq = layer(seq, pos=seq_xyz, cond=cond)
        seq = torch.cat([self._biroad("post_self_attn", seq[:, :2]), seq[:, 2:]], dim=1)

        rot = seq
        for layer in self.rot_layers:
            rot = layer(rot, pos=seq_xyz, cond=cond)
        rot = self.rot_proj(self._biroad("rotation_head", rot[:, :2]))
        pos = seq
        for layer in self.pos_layers:
            pos = layer(pos, pos=seq_xyz, cond=cond)
        pos = self.pos_proj(self._biroad("position_head", pos[:, :2]))
        velocity = self.pos_out(pos)
        if self.config.position_anchor:
            velocity = self._anchored_velocity(pos, velocity, noisy[..., POS], t, enc)
        return torch.cat([velocity, self.rot_out(rot), self.grip_out(pos)], dim=-1)

    def _anchored_velocity(
        self,
        pos: torch.Tensor,
        offset: torch.Tensor,
        noisy_pos: torch.Tensor,
        t: torch.Tensor,
        enc: Mapping[str, torch.Tensor],
    ) -> torch.Tensor:
        """Position by pointing: ``x1 = sum_i w_i xyz_i + offset``, with ``w`` the position tokens' attention over
        the scene and proprio tokens; returned as the flow velocity ``(x1 - x_t) / (1 - t)`` (``1 - t`` floored
        at 0.05), all in normalised coordinates. Regressing a point from features is what a small model learns
        slowly; choosing one it sees, then a short offset, is what a grasp or an approach needs.
        """
        logits = self.anchor_q(pos) @ enc["anchor_keys"].transpose(1, 2) / math.sqrt(pos.shape[-1])  # (B, 2, S)
        anchor = logits.softmax(-1) @ enc["anchor_xyz"]  # (B, 2, 3); keys and points are encoded once
        x1 = anchor + offset
        if self._pointing is not None:  # each denoising step overwrites the last: a prediction leaves its final one
            self._pointing.update(anchor=self._unnorm(anchor).detach(), position=self._unnorm(x1).detach())
        return (x1 - noisy_pos) / (1 - t).clamp(min=0.05)[:, None, None]

    @contextlib.contextmanager
    def pointing(self) -> Iterator[dict[str, torch.Tensor]]:
        """Where each prediction points (``position_anchor``): within the block, after each prediction, the yielded
        dict holds its last denoising step's ``anchor`` (the attention-weighted point) and the ``position`` it gives
        with the offset the head adds, world coordinates ``(B, 2, 3)``; ``position - anchor`` is the offset. Nothing
        else changes: the predictions are the same with it or without (``biroad drift --pointing``)."""
        if not self.config.position_anchor:
            raise ValueError(
                "this flow actor does not point at positions (position_anchor is off): it has no anchor and offset"
            )
        self._pointing = recorded = {}
        try:
            yield recorded
        finally:
            self._pointing = None

    # -- the contract ------------------------------------------------------------------------------

    def _target(self, action: torch.Tensor) -> torch.Tensor:
        """Keyposes (B, 2, 8) -> normalised flow targets (B, 2, 9)."""
        return torch.cat([self._norm(action[..., :3]), quat_to_6d(action[..., 3:7])], dim=-1)

    def compute_loss(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        return self._loss(batch, self.encode(batch))

    @torch.no_grad()
    def predict(self, obs: Mapping[str, Any], generator: torch.Generator | None = None) -> torch.Tensor:
        """The next keypose ``(B, 1, 2, 8)`` (the flow actor's action horizon is one keypose)."""
        return self._predict(obs, self.encode(obs), generator)

    @torch.no_grad()
    def loss_and_predict(
        self, batch: Mapping[str, Any], generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, dict[str, float], torch.Tensor]:
        """As ``compute_loss`` then ``predict``, with the observation encoded once (the encoding is most of a
        forward pass: benchmarks/README.md gives the saving)."""
        enc = self.encode(batch)
        loss, info = self._loss(batch, enc)
        return loss, info, self._predict(batch, enc, generator)

    def _loss(
        self, batch: Mapping[str, Any], enc: Mapping[str, torch.Tensor], keep: dict[str, torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The flow loss; ``keep`` (a dict) receives the noisy input, the time and the output for a second use."""
        action = batch["action"][:, 0].float()  # (B, 2, 8): the next keypose
        x1 = self._target(action)
        gen = batch.get("generator")
        x0 = torch.randn(x1.shape, generator=gen, device=x1.device, dtype=x1.dtype)
        t = torch.sigmoid(torch.randn(x1.shape[0], generator=gen, device=x1.device))  # logit-normal
        xt = t[:, None, None] * x1 + (1 - t[:, None, None]) * x0
        out = self.head(xt, t, enc)
        if keep is not None:
            keep.update(xt=xt, t=t, out=out)
        target = x1 - x0
        cfg = self.config
        l_pos = F.l1_loss(out[..., POS], target[..., POS])
        l_rot = F.l1_loss(out[..., ROT], target[..., ROT])
        l_grip = F.binary_cross_entropy_with_logits(out[..., 9], (action[..., 7] > 0.5).float())
        loss = cfg.pos_loss_weight * l_pos + cfg.rot_loss_weight * l_rot + cfg.gripper_loss_weight * l_grip
        info = {"loss/pos": l_pos.item(), "loss/rot": l_rot.item(), "loss/gripper": l_grip.item()}
        return loss, info

    def mirror_flow(self, x: torch.Tensor, *, velocity: bool = False) -> torch.Tensor:
        """The reflection about y = 0 (arms swapped) of flow points ``(B, 2, 9)`` (normalised xyz, 6D rotation), or
        of velocities: y -> -y is ``y_n -> -y_n - 2 (hi + lo) / (hi - lo)`` in normalised coordinates (the offset
        drops out of a velocity), and ``R -> M R M`` with ``M = diag(1, -1, 1)`` maps the 6D columns ``(c1, c2)``
        to ``(M c1, -M c2)``."""
        lo, hi = self.pos_min[1], self.pos_max[1]
        sign = x.new_tensor([1, -1, 1, 1, -1, 1, -1, 1, -1])
        y = x.flip(-2) * sign
        if not velocity:
            y = y - F.pad((2 * (hi + lo) / (hi - lo)).reshape(1), (1, 7))
        return y

    def mirror_consistency(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, float], torch.Tensor]:
        """The flow loss of ``batch`` and a mirror-consistency penalty (EquiBim-style, soft): at the same flow time,
        the velocity predicted for the mirrored observation (``batch["mirrored"]``, ``biroad.data.augment.mirror``)
        and the mirrored noisy action must be the mirrored velocity (L1; the gripper logits swap arms). Returns
        (loss, info, penalty)."""
        keep: dict[str, torch.Tensor] = {}
        loss, info = self._loss(batch, self.encode(batch), keep)
        mirrored = {**batch, **batch["mirrored"]}
        out_m = self.head(self.mirror_flow(keep["xt"]), keep["t"], self.encode(mirrored))
        out = keep["out"]
        penalty = F.l1_loss(out_m[..., :9], self.mirror_flow(out[..., :9], velocity=True)) + F.l1_loss(
            out_m[..., 9], out[..., 9].flip(-1)
        )
        return loss, info, penalty

    def _predict(
        self, obs: Mapping[str, Any], enc: Mapping[str, torch.Tensor], generator: torch.Generator | None
    ) -> torch.Tensor:
        b = obs["rgb"].shape[0]
        device = obs["rgb"].device
        x = torch.randn((b, 2, 9), generator=generator, device=device) * self.config.flow_noise
        steps = self.config.flow_steps
        out = None
        for i in range(steps):
            t = torch.full((b,), i / steps, device=device)
            out = self.head(x, t, enc)
            x = x + out[..., :9] / steps
        assert out is not None
        pos = self._unnorm(x[..., POS])
        quat = sixd_to_quat(x[..., ROT])
        grip = (torch.sigmoid(out[..., 9:10]) > 0.5).float()
        return torch.cat([pos, quat, grip], dim=-1)[:, None]  # (B, 1, 2, 8)


register_policy(
    "flow_actor",
    config=FlowActorConfig,
    presets=PRESETS,
    display_name="3DFA",
    train_defaults=TRAIN_DEFAULTS,
    inference_fields=INFERENCE_FIELDS,
)(FlowActor)

__all__ = ["STAGES", "FlowActor", "FlowActorConfig"]
