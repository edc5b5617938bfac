"""The π0-style policy: its attention mask, the prefix cache, BiRoAD on the suffix, the presets."""

from __future__ import annotations

import pytest
import torch

from biroad.nn import BiRoAD, PairedMLP
from biroad.policies import make_policy
from biroad.policies.pi0.layers import block_mask
from tests.helpers import INSTRUCTIONS, fitted, synthetic_batch


def pi0(**kw):
    torch.manual_seed(0)
    return fitted(make_policy("pi0", "debug", instructions=INSTRUCTIONS, **kw)).eval()


def test_block_mask_is_pi0s():
    # prefix of 3 (the last padding), a state token, 2 action tokens
    valid = torch.tensor([[True, True, False, True, True, True]])
    blocks = torch.tensor([0, 0, 0, 1, 2, 2])
    m = block_mask(valid, blocks)[0]
    assert m[:2, :2].all() and not m[:3, 3:].any()  # the prefix is bidirectional and never sees the suffix
    assert not m[:, 2].any()  # nobody attends padding
    assert m[3, :2].all() and m[3, 3] and not m[3, 4:].any()  # the state sees the prefix and itself, no action
    assert m[4:, [0, 1, 3, 4, 5]].all()  # actions see everything valid


@pytest.mark.parametrize("biroad", [None, "biroad"])
@pytest.mark.parametrize("horizon", [1, 3])
def test_cached_and_uncached_sampling_give_the_same_keyposes(biroad, horizon):
    policy = pi0(biroad=biroad, action_horizon=horizon)
    batch = synthetic_batch(policy, b=3)
    enc = policy.encode(batch)
    x, t = torch.randn(3, horizon, 2, 10), torch.rand(3)
    torch.testing.assert_close(policy.velocity(enc, x, t), policy.velocity(enc, x, t, cached=False))
    with torch.no_grad():
        cached = policy._sample(batch, enc, torch.Generator().manual_seed(4))
        uncached = policy._sample(batch, enc, torch.Generator().manual_seed(4), cached=False)
    torch.testing.assert_close(cached, uncached)
    assert cached.shape == (3, horizon, 2, 8)


def test_the_prefix_never_sees_the_actions_and_the_state_sees_no_action():
    policy = pi0()
    enc = policy.encode(synthetic_batch(policy, b=2))
    mask, positions = policy._sequence(enc, 1)
    sp = enc["prefix"].shape[1]
    x = torch.randn(2, 1, 2, 10)
    outs = []
    for shift in (0.0, 1.0):
        suffix = policy._suffix_tokens(enc, x + shift, torch.full((2,), 0.5))
        outs.append(policy.transformer(enc["prefix"], suffix, mask, positions))
    (p0, s0, _), (p1, s1, _) = outs
    assert torch.equal(p0, p1) and torch.equal(s0[:, 0], s1[:, 0])  # the prefix and the state token
    assert not torch.allclose(s0[:, 1], s1[:, 1])  # the action token moves with its action
    assert positions[0, sp:].tolist() == [int(enc["valid"][0].sum()), int(enc["valid"][0].sum()) + 1]


def test_a_fresh_pi0_with_biroad_on_the_suffix_computes_what_pi0_computes():
    plain = pi0()
    with_biroad = pi0(biroad="biroad", biroad_head=False, biroad_layers=(0, 1))
    missing, unexpected = with_biroad.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and missing and all(k.startswith("suffix_") for k in missing)
    batch = synthetic_batch(plain, b=2)
    for p in (plain, with_biroad):
        p.reset()
    a = plain.predict(batch, generator=torch.Generator().manual_seed(1))
    b = with_biroad.predict(batch, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a, b)
    # trained a little, the zero-initialised merge moves, and so does the prediction
    with torch.no_grad():
        for m in with_biroad.suffix_merge.values():
            m.weight.add_(0.1)
    assert not torch.equal(a, with_biroad.predict(batch, generator=torch.Generator().manual_seed(1)))


def test_biroad_sits_where_the_paper_puts_it():
    plain = pi0()
    assert plain.head_biroad is None and len(plain.suffix_biroad) == 0
    full = pi0(biroad="biroad")
    assert isinstance(full.head_biroad, BiRoAD) and list(full.suffix_biroad) == [str(full.config.depth - 1)]
    mlp = pi0(biroad="paired_mlp", biroad_layers=(0,))
    assert isinstance(mlp.head_biroad, PairedMLP) and list(mlp.suffix_biroad) == ["0"]
    # the plain model has the same per-arm head, so the comparison is of BiRoAD alone
    assert plain.arm_split.weight.shape == full.arm_split.weight.shape and plain.action_out.in_features < 24
    assert full.training is False
    loss, _ = pi0(biroad="biroad").train().compute_loss(synthetic_batch(full))
    loss.backward()
    with pytest.raises(ValueError, match="not layers of a 2-layer expert"):
        make_policy("pi0", "debug", biroad="biroad", biroad_layers=(2,))
    with pytest.raises(ValueError, match="biroad must be one of"):
        make_policy("pi0", "debug", biroad="yes")


def test_labels_say_from_scratch_unless_pretrained():
    from biroad.policies.base import policy_label

    cfg = make_policy("pi0", "debug").config
    assert policy_label("pi0", cfg) == "π0-arch. (from scratch)"
    assert policy_label("pi0", cfg.replace(biroad="biroad")) == "π0-arch. (from scratch) + BiRoAD"
    assert policy_label("pi0", cfg.replace(biroad="biroad", biroad_head=False)) == (
        "π0-arch. (from scratch) + BiRoAD (no head)"
    )
    assert policy_label("pi0", cfg.replace(pretrained="w.safetensors")) == "π0"


def test_the_paper_preset_has_pi0s_size_without_allocating_it():
    """π0 = PaliGemma 3B (SigLIP So400m/14 at 224 + Gemma 2B, PaliGemma's 257,152-token vocabulary) and a Gemma
    300M action expert. Published: Gemma 2B has 1,981,884,416 non-embedding parameters (the Gemma report's
    table 2); PaliGemma 3B has 2.92B parameters (its model card); π0 has 3.3B (its paper, rounded)."""
    with torch.device("meta"):
        policy = make_policy("pi0", "paper", instructions=INSTRUCTIONS)
    assert all(p.is_meta for p in policy.parameters())
    count = lambda *mods: sum(p.numel() for m in mods for p in m.parameters())  # noqa: E731
    gemma = count(*(layer[0] for layer in policy.transformer.layers), policy.transformer.final_norms[0])
    expert = count(*(layer[1] for layer in policy.transformer.layers), policy.transformer.final_norms[1])
    paligemma = count(policy.vit, policy.embed) + gemma
    assert gemma == pytest.approx(1_981_884_416, rel=0.01)
    assert paligemma == pytest.approx(2.92e9, rel=0.01)
    assert expert == pytest.approx(300e6, rel=0.05)  # "300M": Gemma 300M's variant in openpi has 311M
    assert count(policy) == pytest.approx(3.3e9, rel=0.02)
    assert policy.config.vit_image_size == 224 and policy.vit.pos.shape[1] == 256  # 16 x 16 patches of 14 px


def test_the_pretrained_file_loads_the_vlm_and_the_expert_strictly(tmp_path):
    from safetensors.torch import save_file

    from biroad.nn import WeightsError

    source = pi0()
    parts = {f"{p}.{k}": v for p in ("vit", "embed", "transformer") for k, v in getattr(source, p).state_dict().items()}
    save_file({k: v.contiguous() for k, v in parts.items()}, str(tmp_path / "w.safetensors"))
    torch.manual_seed(1)
    fresh = make_policy("pi0", "debug", instructions=INSTRUCTIONS, pretrained=str(tmp_path / "w.safetensors"))
    assert not torch.equal(fresh.embed.weight, source.embed.weight)  # building reads no file
    fresh.load_pretrained()
    assert torch.equal(fresh.embed.weight, source.embed.weight)
    assert torch.equal(fresh.transformer.layers[1][1].q.weight, source.transformer.layers[1][1].q.weight)
    parts.pop("embed.weight")
    save_file({k: v.contiguous() for k, v in parts.items()}, str(tmp_path / "bad.safetensors"))
    with pytest.raises(WeightsError, match=r"missing \['embed.weight'\]"):
        make_policy(
            "pi0", "debug", instructions=INSTRUCTIONS, pretrained=str(tmp_path / "bad.safetensors")
        ).load_pretrained()


def test_the_cpu_presets_pointing_lands_on_what_the_policy_sees():
    """With no offset and no preference (uniform attention), each arm's position is the mean of the candidate
    points (every patch's world point and every proprio point), exactly: the flow's last step lands there."""
    policy = pi0(patch_xyz=True, position_anchor=True, flow_noise=0.0)
    batch = synthetic_batch(policy)
    loss, _ = policy.train().compute_loss(batch)
    loss.backward()
    assert torch.isfinite(loss) and policy.anchor_q.weight.grad.abs().sum() > 0
    policy.eval()
    with torch.no_grad():
        policy.anchor_q.weight.zero_()
        policy.anchor_q.bias.zero_()
        policy.action_out.weight[:3].zero_()
        policy.action_out.bias[:3].zero_()
    enc = policy.encode(batch)
    patches = (policy.config.image_size // policy.config.patch_size) ** 2 * len(policy.config.cameras)
    assert enc["anchor_xyz"].shape[1] == patches + 2 * policy.config.nhist
    mean = enc["anchor_xyz"].mean(1)  # (B, 3), normalised
    expected = (mean + 1.0) / 2.0 * (policy.pos_max - policy.pos_min) + policy.pos_min
    out = policy.predict(batch)
    torch.testing.assert_close(out[:, 0, :, :3], expected[:, None].expand(-1, 2, -1), atol=1e-5, rtol=1e-5)
    assert "anchor_keys" not in pi0().encode(batch)
