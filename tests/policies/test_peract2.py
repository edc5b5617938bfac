"""PerAct2-style: the voxel grid, the discretised actions, SE(3) augmentation, the per-arm latent halves."""

from __future__ import annotations

import math

import pytest
import roma
import torch

from biroad.policies import make_policy
from biroad.policies.peract2.modeling import bins_to_quat, euler_bins
from tests.helpers import INSTRUCTIONS, fitted, synthetic_batch


def _policy(**overrides):
    torch.manual_seed(0)
    return fitted(make_policy("peract2", "debug", instructions=INSTRUCTIONS, **overrides)).eval()


def test_a_point_lands_in_its_voxel_with_its_colour():
    policy = _policy()
    g = policy.config.grid
    p = torch.tensor([[[0.31, 0.12, 1.01], [0.31, 0.12, 1.01], [5.0, 5.0, 5.0]]])  # twice the same, one outside
    colours = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]])
    grid = policy.voxelize(p, colours)  # (1, G^3, 10)
    assert grid.shape == (1, g**3, 10)
    flat = int(policy.voxel_of(p[0, 0]))
    cell = grid[0, flat]
    assert grid[0, :, 6].sum() == 1  # one occupied voxel: the outside point is dropped
    torch.testing.assert_close(cell[3:6], torch.tensor([0.5, 0.0, 0.5]))  # the mean colour
    assert cell[6] == 1.0
    centre = policy.voxel_centre(torch.tensor(flat))
    assert ((centre - p[0, 0]).abs() <= (policy.pos_max - policy.pos_min) / g / 2 + 1e-6).all()


@pytest.mark.parametrize("voxel_kernel", [1, 3])
def test_the_channels_last_layers_compute_what_the_3d_convolutions_compute(voxel_kernel):
    """The full-resolution path is Conv3d / ConvTranspose3d arithmetic done as matrix products (modeling.py)."""
    import torch.nn.functional as F

    policy = _policy(grid=12, patch=3, voxel_kernel=voxel_kernel)
    g, b = policy.config.grid, 2
    grid = torch.rand(b, g**3, 10, generator=torch.Generator().manual_seed(0))
    volume = policy.to_volume(grid)
    torch.testing.assert_close(policy.from_volume(volume), grid, rtol=0, atol=0)
    # the volume is in x, y, z order: voxel (x, y, z) of the volume is the voxel whose cell_of is (x, y, z)
    cells = policy.cell_of(torch.arange(g**3))
    torch.testing.assert_close(volume[:, :, cells[:, 0], cells[:, 1], cells[:, 2]].transpose(1, 2), grid)
    full = policy._full_resolution(grid)
    reference = policy.voxel_conv(volume)
    torch.testing.assert_close(full, policy.from_volume(reference))
    tokens = policy._patchify(full)
    torch.testing.assert_close(tokens, policy.patchify(reference).flatten(2).transpose(1, 2))
    n = g // policy.config.patch
    up = policy._upsample(tokens)
    up_volume = policy.upsample(tokens.transpose(1, 2).reshape(b, -1, n, n, n))
    torch.testing.assert_close(up, policy.from_volume(up_volume))
    dense = F.gelu(F.linear(torch.cat([up, full], -1), policy.dense[0].weight.flatten(1), policy.dense[0].bias))
    torch.testing.assert_close(dense, policy.from_volume(policy.dense(torch.cat([up_volume, reference], 1))))


def test_flat_voxel_indices_and_cells_are_inverse():
    policy = _policy(grid=12, patch=3)
    flat = torch.arange(12**3)
    cells = policy.cell_of(flat)
    assert (cells >= 0).all() and (cells < 12).all() and len({tuple(c) for c in cells.tolist()}) == 12**3
    assert torch.equal(policy.flat_of(cells), flat)


def test_rotation_bins_round_trip_within_half_a_bin():
    q = torch.nn.functional.normalize(torch.randn(500, 4, generator=torch.Generator().manual_seed(0)), dim=-1)
    back = bins_to_quat(euler_bins(q, 72), 72)
    angle = roma.rotvec_geodesic_distance(roma.unitquat_to_rotvec(q), roma.unitquat_to_rotvec(back))
    assert angle.max() <= 3 * math.radians(2.5) + 1e-4  # each angle off by half a bin at most, 3 rotations


def test_augmentation_moves_the_scene_and_the_targets_together():
    policy = _policy(aug_translation=0.1, aug_yaw=30.0)
    batch = synthetic_batch(policy, b=4)
    target = batch["action"].float()
    points = target[:, 0, :, :3].clone()  # a scene point at each arm's target
    proprio = batch["proprio"].float()
    moved_points, moved_proprio, moved_target = policy._augment(
        points, proprio, target, torch.Generator().manual_seed(3)
    )
    torch.testing.assert_close(moved_points, moved_target[:, 0, :, :3])
    torch.testing.assert_close(moved_proprio[:, -1], moved_target[:, 0])  # the same pose, moved alike
    assert not torch.allclose(moved_target, target)  # something moved
    # the distance between the arms' targets is kept (a rigid motion)
    torch.testing.assert_close(
        (moved_target[:, 0, 0, :3] - moved_target[:, 0, 1, :3]).norm(dim=-1),
        (target[:, 0, 0, :3] - target[:, 0, 1, :3]).norm(dim=-1),
    )
    still = _policy(aug_translation=0.0, aug_yaw=0.0)
    same = still._augment(points, proprio, target, torch.Generator().manual_seed(3))
    torch.testing.assert_close(same[2], target)


def test_each_arms_latents_attend_within_their_half_first():
    policy = make_policy("peract2", "debug", instructions=INSTRUCTIONS, latents=6)
    mask = policy.within_mask
    assert mask.shape == (6, 6)
    assert not mask[:3, :3].any() and not mask[3:, 3:].any() and mask[:3, 3:].all() and mask[3:, :3].all()
    with pytest.raises(ValueError, match="even"):
        make_policy("peract2", "debug", latents=5)
    with pytest.raises(ValueError, match="action_horizon must be 1"):
        make_policy("peract2", "debug", action_horizon=2)


@pytest.mark.slow
def test_peract2_learns_a_batch():
    torch.manual_seed(0)
    policy = fitted(make_policy("peract2", "debug", instructions=INSTRUCTIONS, dropout=0.0, aug_yaw=0.0,
                                aug_translation=0.0)).train()  # fmt: skip
    batch = {**synthetic_batch(policy, b=4), "generator": None}
    opt = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    first = None
    for _ in range(150):
        loss, _ = policy.compute_loss(batch)
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.3 * first, (first, loss.item())
    policy.eval()
    pred = policy.predict(batch)[:, 0]
    assert torch.equal(pred[..., 7], batch["action"][:, 0, :, 7])  # the gripper states it was taught


def test_a_smoothed_heat_map_target_peaks_at_the_target_and_narrows_to_one_hot():
    import torch.nn.functional as F

    logits = torch.randn(3, 12**3, generator=torch.Generator().manual_seed(0))
    narrow, wide = (_policy(grid=12, patch=3, heatmap_sigma=s) for s in (0.05, 2.0))
    voxel = wide.flat_of(torch.tensor([[0, 0, 0], [5, 6, 7], [11, 3, 2]]))
    torch.testing.assert_close(narrow._smoothed_ce(logits, voxel), F.cross_entropy(logits, voxel))  # PerAct's one-hot
    # the smoothed loss is lowest for logits that are the Gaussian's own log-probabilities, peaked at the target
    peaked = torch.zeros(3, 12**3)
    peaked[torch.arange(3), voxel] = 10.0
    cells = wide.cell_of(torch.arange(12**3)).float()
    gauss = -(cells[None] - wide.cell_of(voxel).float()[:, None]).square().sum(-1) / 8.0
    assert wide._smoothed_ce(gauss, voxel) < wide._smoothed_ce(peaked, voxel)
    assert wide._smoothed_ce(gauss, voxel) < wide._smoothed_ce(gauss.roll(1, dims=0), voxel)  # others' targets
    wide.train()
    _, info = wide.compute_loss({**synthetic_batch(wide, b=2), "generator": torch.Generator().manual_seed(0)})
    assert info["loss/translation_nll"] > 0 and info["loss/translation"] > 0  # both logged: nll is comparable
    with pytest.raises(ValueError, match="heatmap_sigma"):
        make_policy("peract2", "debug", heatmap_sigma=-1.0)


def test_the_token_convolutions_read_each_patch_s_neighbours_in_the_grid():
    """A kernel that copies the token below (z - 1) moves every token one patch up, in the tokens' x, y, z order."""
    from torch import nn

    policy = _policy(grid=12, patch=3, token_convs=1)  # 4^3 tokens
    block = policy.token_convs[0]
    block[0], block[2] = nn.Identity(), nn.Identity()  # the convolution alone
    conv = block[1]
    with torch.no_grad():
        conv.weight.zero_()
        conv.bias.zero_()
        conv.weight[:, :, 1, 1, 0] = torch.eye(conv.in_channels)  # out(x, y, z) = in(x, y, z - 1)
    n, d = 4, policy.config.input_dim
    tokens = torch.randn(2, n**3, d, generator=torch.Generator().manual_seed(0))
    q = torch.stack(torch.meshgrid(*[torch.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)  # x, y, z order
    below = torch.tensor([((x * n + y) * n + z - 1) if z > 0 else -1 for x, y, z in q.tolist()])
    want = tokens + torch.where((below >= 0)[None, :, None], tokens[:, below.clamp(min=0)], 0.0)
    torch.testing.assert_close(policy._token_convs(tokens), want)
    plain = _policy(grid=12, patch=3)
    assert plain._token_convs(tokens) is tokens  # PerAct's decoder: none
    with pytest.raises(ValueError, match="token_convs"):
        make_policy("peract2", "debug", token_convs=-1)


def test_the_heat_maps_are_the_distributions_predict_takes_its_voxels_from():
    policy = _policy(token_convs=1)
    batch = synthetic_batch(policy, b=3)
    probs = policy.heatmaps(batch)  # (B, 2, G^3)
    assert probs.shape == (3, 2, policy.config.grid**3)
    torch.testing.assert_close(probs.sum(-1), torch.ones(3, 2))
    xyz = policy.predict(batch)[:, 0, :, :3]
    torch.testing.assert_close(xyz, policy.voxel_centre(probs.argmax(-1)))


def test_with_arm_decoders_each_arm_s_heat_map_is_decoded_from_its_own_latent_half():
    """PerAct2's two decoders: what arm 0's decoder does moves arm 0's heat map, gripper and rotation only."""
    policy = _policy(arm_decoders=True, token_convs=1, dropout=0.0)
    batch = synthetic_batch(policy, b=2)
    inputs = policy._inputs(batch)
    heat, rest = policy.forward_heads(batch, *inputs)
    assert heat.shape == (2, 2, policy.config.grid**3) and rest.shape[:2] == (2, 2)
    with torch.no_grad():
        for p in policy.arm_decode_cross[0].parameters():
            p.add_(0.5 * torch.randn_like(p))
    heat2, rest2 = policy.forward_heads(batch, *inputs)
    assert not torch.allclose(heat2[:, 0], heat[:, 0]) and not torch.allclose(rest2[:, 0], rest[:, 0])
    torch.testing.assert_close(heat2[:, 1], heat[:, 1])
    torch.testing.assert_close(rest2[:, 1], rest[:, 1])
    policy.train()
    loss, _ = policy.compute_loss({**batch, "generator": torch.Generator().manual_seed(0)})
    loss.backward()
    assert all(p.grad is not None for p in policy.arm_decode_cross.parameters())
    assert not hasattr(policy, "decode_cross") and not hasattr(_policy(), "arm_decode_cross")
