"""DP3: the cropped, farthest-point-sampled cloud, the U-Net's horizon, diffusers' DDPM/DDIM, learning a batch."""

from __future__ import annotations

import pytest
import torch

from biroad.policies import make_policy
from biroad.policies.dp3.modeling import ConditionalUnet1D
from tests.helpers import INSTRUCTIONS, fitted, synthetic_batch


def test_the_cloud_is_cropped_to_the_workspace_and_sampled():
    torch.manual_seed(0)
    policy = fitted(make_policy("dp3", "debug", instructions=INSTRUCTIONS, num_points=8)).eval()
    batch = synthetic_batch(policy, b=2)
    points = policy.sample_points(batch)
    assert points.shape == (2, 8, 3)
    margin = 2 * policy.config.crop_margin / (policy.pos_max - policy.pos_min)  # the margin, normalised
    assert (points >= -1 - margin - 1e-5).all() and (points <= 1 + margin + 1e-5).all()
    # a camera far outside the workspace contributes nothing
    far = {**batch, "extrinsics": batch["extrinsics"].clone()}
    far["extrinsics"][:, 1:, :3, 3] += 100.0
    kept = policy.sample_points(far)
    assert (kept.abs() <= 1 + margin + 1e-5).all()


def test_training_keeps_each_observations_samples_and_gives_the_same_points():
    torch.manual_seed(0)
    policy = fitted(make_policy("dp3", "debug", instructions=INSTRUCTIONS, num_points=8))
    batch = synthetic_batch(policy, b=3)
    fresh = policy.eval().sample_points(batch)
    assert len(policy._point_cache) == 0  # evaluation keeps nothing
    policy.train()
    first = policy.sample_points(batch)
    assert len(policy._point_cache) == 3 and torch.equal(first, fresh)
    # a batch of two seen rows and one new one (another camera pose): only the new one is sampled
    other = {k: v[:1].clone() for k, v in batch.items() if isinstance(v, torch.Tensor)}
    other["extrinsics"][:, 0, :3, 3] += 0.01
    mixed = {k: torch.cat([batch[k][1:], other[k]]) for k in ("depth", "intrinsics", "extrinsics")}
    want = policy.eval().sample_points(mixed)
    calls = []
    sample = policy._sample_points
    policy._sample_points = lambda *a: calls.append(a[0].shape[0]) or sample(*a)
    got = policy.train().sample_points(mixed)
    assert calls == [1] and torch.equal(got, want)
    assert torch.equal(policy.sample_points(batch), fresh) and calls == [1]  # all three from the cache
    off = fitted(make_policy("dp3", "debug", instructions=INSTRUCTIONS, num_points=8, point_cache_mb=0)).train()
    off.sample_points(batch)
    assert len(off._point_cache) == 0
    with pytest.raises(ValueError, match="point_cache_mb"):
        make_policy("dp3", "debug", point_cache_mb=-1)


def test_validations_one_call_equals_the_two_and_keeps_the_rows_samples():
    torch.manual_seed(0)
    policy = fitted(make_policy("dp3", "debug", instructions=INSTRUCTIONS, num_points=8)).eval()
    batch = synthetic_batch(policy, b=3)
    with torch.no_grad():
        loss, info = policy.compute_loss({**batch, "generator": torch.Generator().manual_seed(5)})
        pred = policy.predict(batch, generator=torch.Generator().manual_seed(6))
    assert len(policy._point_cache) == 0
    for _ in range(2):  # the second time from the kept samples
        loss2, info2, pred2 = policy.loss_and_predict(
            {**batch, "generator": torch.Generator().manual_seed(5)}, generator=torch.Generator().manual_seed(6)
        )
        assert torch.equal(loss, loss2) and info == info2 and torch.equal(pred, pred2)
        assert len(policy._point_cache) == 3


def test_the_unet_keeps_the_horizon_and_the_config_refuses_one_it_cannot_halve():
    net = ConditionalUnet1D(20, 12, (8, 16, 32), kernel=5, groups=4, step_dim=8)
    out = net(torch.randn(3, 20, 4), torch.tensor([0, 5, 9]), torch.randn(3, 12))
    assert out.shape == (3, 20, 4)
    with pytest.raises(ValueError, match="divisible by 4"):
        make_policy("dp3", "cpu", action_horizon=6)


def test_sampling_is_ddim_from_the_generators_noise():
    from diffusers.schedulers.scheduling_ddim import DDIMScheduler
    from diffusers.schedulers.scheduling_ddpm import DDPMScheduler

    torch.manual_seed(0)
    policy = fitted(make_policy("dp3", "debug", instructions=INSTRUCTIONS)).eval()
    assert isinstance(policy._train_sched, DDPMScheduler) and isinstance(policy._sample_sched, DDIMScheduler)
    assert policy._train_sched.config.prediction_type == "sample"
    batch = synthetic_batch(policy, b=2)
    a = policy.predict(batch, generator=torch.Generator().manual_seed(1))
    b = policy.predict(batch, generator=torch.Generator().manual_seed(1))
    c = policy.predict(batch, generator=torch.Generator().manual_seed(2))
    assert torch.equal(a, b) and not torch.equal(a, c)


@pytest.mark.slow
def test_dp3_learns_a_batch_of_chunks():
    torch.manual_seed(0)
    policy = fitted(make_policy("dp3", "debug", instructions=INSTRUCTIONS)).train()
    batch = synthetic_batch(policy, b=4)
    opt = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    losses = []
    for step in range(150):
        loss, _ = policy.compute_loss({**batch, "generator": torch.Generator().manual_seed(step)})
        losses.append(loss.item())
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert sum(losses[-30:]) < 0.3 * sum(losses[:30]), (losses[:3], losses[-3:])
