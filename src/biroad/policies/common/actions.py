"""The action space the keypose policies share: per arm a normalised position, a 6D rotation and the gripper.

Per arm, an action is ``[xyz (3) in [-1, 1] over the workspace bounds, the 6D rotation (6), gripper (1: +1 open,
-1 closed)]``: continuous (a quaternion's double cover is not) and already of unit scale, so flows, diffusion and
regression heads all work in it. Keyposes are ``[x, y, z, qx, qy, qz, qw, gripper_open]`` in the world frame.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn

from biroad.policies.common.geometry import quat_to_6d, sixd_to_quat

ARM_ACTION = 10  # per arm: xyz, 6D rotation, gripper
POS, ROT, GRIP = slice(0, 3), slice(3, 9), slice(9, 10)


def padded_bounds(stats: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """The workspace bounds from ``stats["pos_min"]``, ``stats["pos_max"]`` (3,), the training positions' range
    padded by 5% of it on each side, 2 cm at least."""
    lo, hi = torch.as_tensor(stats["pos_min"]).float(), torch.as_tensor(stats["pos_max"]).float()
    pad = torch.clamp(0.05 * (hi - lo), min=0.02)
    return lo - pad, hi + pad


def normalise_xyz(xyz: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    return 2.0 * (xyz - lo) / (hi - lo) - 1.0


def encode_keyposes(keyposes: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """Keyposes ``(..., 2, 8)`` -> actions ``(..., 2, 10)``."""
    grip = torch.where(keyposes[..., 7:8] > 0.5, 1.0, -1.0)
    return torch.cat([normalise_xyz(keyposes[..., :3], lo, hi), quat_to_6d(keyposes[..., 3:7]), grip], dim=-1)


def decode_actions(actions: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """Actions ``(..., 2, 10)`` -> keyposes ``(..., 2, 8)``; the gripper is open where its value is above 0."""
    xyz = (actions[..., POS] + 1.0) / 2.0 * (hi - lo) + lo
    grip = (actions[..., GRIP] > 0).float()
    return torch.cat([xyz, sixd_to_quat(actions[..., ROT]), grip], dim=-1)


class WorkspaceBounds(nn.Module):
    """A policy's workspace normaliser: buffers ``pos_min``, ``pos_max`` (3,) and ``normalizer_fitted``, part of the
    state dict; ``fit_normalizer`` sets them from the training data (``padded_bounds``)."""

    def init_workspace(self) -> None:
        self.register_buffer("pos_min", torch.full((3,), -1.0))
        self.register_buffer("pos_max", torch.full((3,), 1.0))
        self.register_buffer("normalizer_fitted", torch.zeros((), dtype=torch.bool))

    def fit_normalizer(self, stats: Mapping[str, torch.Tensor]) -> None:
        """``stats["pos_min"]``, ``stats["pos_max"]`` (3,): bounds of the training positions (``padded_bounds``)."""
        lo, hi = padded_bounds(stats)
        self.pos_min.copy_(lo)
        self.pos_max.copy_(hi)
        self.normalizer_fitted.fill_(True)

    def target_actions(self, batch: Mapping[str, torch.Tensor], horizon: int) -> torch.Tensor:
        """The batch's next ``horizon`` keyposes as actions ``(B, K, 2, 10)``; a batch with fewer is refused."""
        target = batch["action"][:, :horizon].float()
        if target.shape[1] != horizon:
            raise ValueError(
                f"expected actions (B, {horizon}, 2, 8) for action_horizon {horizon}, got {tuple(target.shape)}"
            )
        return encode_keyposes(target, self.pos_min, self.pos_max)

    def check_fitted(self) -> None:
        if not bool(self.normalizer_fitted):
            raise RuntimeError("the policy's workspace normaliser is not set: call fit_normalizer (training does)")
