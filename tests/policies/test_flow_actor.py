"""The flow actor, its building blocks and the policy registry."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest
import torch

from biroad.policies import get_policy, list_policies, make_policy, register_policy, with_inference
from biroad.policies.common.attention import AttentionBlock
from biroad.policies.common.geometry import depth_to_pcd, farthest_point_sampling, quat_to_6d, sixd_to_quat
from biroad.policies.common.text import Tokenizer, build_vocab
from biroad.policies.flow_actor import PLACEMENTS, STAGES, TRAIN_DEFAULTS
from biroad.sim.render import depth_to_points
from tests.helpers import INSTRUCTIONS, fitted, synthetic_batch


@pytest.mark.parametrize("name", ["flow_actor"])  # every preset: the paper-size π0 is too large for a CPU test
@pytest.mark.parametrize("preset", ["debug", "cpu", "paper"])
@pytest.mark.parametrize("biroad", [None, "biroad"])
def test_every_policy_and_preset_trains_and_predicts(name, preset, biroad):
    torch.manual_seed(0)
    policy = fitted(make_policy(name, preset, instructions=INSTRUCTIONS, biroad=biroad))
    batch = synthetic_batch(policy)
    loss, info = policy.compute_loss(batch)
    assert torch.isfinite(loss) and loss > 0
    assert {"loss/pos", "loss/rot", "loss/gripper"} <= set(info)
    loss.backward()
    grads = [p.grad for p in policy.parameters() if p.requires_grad]
    assert all(g is not None for g in grads[:5])
    policy.eval()
    out = policy.predict(batch, generator=torch.Generator().manual_seed(1))
    assert out.shape == (2, policy.action_horizon, 2, 8) and torch.isfinite(out).all()
    torch.testing.assert_close(out[..., 3:7].norm(dim=-1), torch.ones(2, policy.action_horizon, 2))
    assert set(out[..., 7].unique().tolist()) <= {0.0, 1.0}
    again = policy.predict(batch, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(out, again)  # seeded inference is deterministic


def _flow_policies_with_biroad() -> list[str]:
    """The registered policies that sample a flow (``flow_noise``) and take BiRoAD (``biroad``)."""
    return [n for n in list_policies() if {"biroad", "flow_noise"} <= {f.name for f in fields(get_policy(n).config)}]


@pytest.mark.parametrize("name", _flow_policies_with_biroad())
@pytest.mark.parametrize("biroad", [None, "biroad"])
def test_loss_and_predict_equal_the_two_calls(name, biroad):
    """Validation's one call gives exactly the loss and the keyposes of ``compute_loss`` then ``predict``, with the
    same generators drawn in the same order (the flow actor encodes the observation once for both)."""
    torch.manual_seed(0)
    policy = fitted(make_policy(name, "debug", instructions=INSTRUCTIONS, biroad=biroad)).eval()
    assert policy.config.flow_noise > 0  # the prediction does draw from its generator
    batch = synthetic_batch(policy, b=3)

    def two_calls(g_loss, g_pred):
        with torch.no_grad():
            loss, info = policy.compute_loss({**batch, "generator": g_loss})
            return loss, info, policy.predict(batch, generator=g_pred)

    def one_call(g_loss, g_pred):
        return policy.loss_and_predict({**batch, "generator": g_loss}, generator=g_pred)

    def seeded(*seeds):
        gens = {s: torch.Generator().manual_seed(s) for s in seeds}
        return gens[seeds[0]], gens[seeds[-1]]

    # a generator each, and one for both as validation passes it (the loss's draws come first)
    for seeds in ((5, 6), (7,)):
        (loss, info, pred), (loss2, info2, pred2) = two_calls(*seeded(*seeds)), one_call(*seeded(*seeds))
        assert torch.equal(loss, loss2) and info == info2 and torch.equal(pred, pred2)


@pytest.mark.parametrize("placement", sorted(PLACEMENTS))
@pytest.mark.parametrize("shared", [True, False])
@pytest.mark.parametrize("variant", ["biroad", "paired_mlp"])
def test_each_placement_touches_exactly_its_stages(placement, shared, variant):
    policy = fitted(
        make_policy(
            "flow_actor",
            "debug",
            instructions=INSTRUCTIONS,
            biroad=variant,
            biroad_placement=placement,
            biroad_shared=shared,
        )
    )
    policy.compute_loss(synthetic_batch(policy))
    assert sorted(policy.stage_calls) == sorted(PLACEMENTS[placement])
    assert set(PLACEMENTS[placement]) <= set(STAGES)
    names = set(policy.biroad)
    assert names == ({"shared"} if shared else set(PLACEMENTS[placement]))


def test_without_biroad_no_stage_runs_and_biroad_adds_its_parameters():
    plain = fitted(make_policy("flow_actor", "debug", instructions=INSTRUCTIONS))
    plain.compute_loss(synthetic_batch(plain))
    assert plain.stage_calls == [] and len(plain.biroad) == 0
    with_b = make_policy("flow_actor", "debug", instructions=INSTRUCTIONS, biroad="biroad")
    n = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    from biroad.nn import BiRoAD

    assert n(with_b) - n(plain) == n(BiRoAD(plain.config.embedding_dim))


def test_stage_outputs_change_with_biroad_in_direct_mode():
    # in direct mode the stage replaces the features: changing BiRoAD's weights changes the output
    policy = fitted(
        make_policy(
            "flow_actor",
            "debug",
            instructions=INSTRUCTIONS,
            biroad="biroad",
            biroad_mode="direct",
            biroad_placement="late",
        )
    )
    policy.eval()
    batch = synthetic_batch(policy)
    enc = policy.encode(batch)
    x, t = torch.randn(2, 2, 9), torch.full((2,), 0.3)
    a = policy.head(x, t, enc)
    with torch.no_grad():
        for p in policy.biroad.parameters():
            p.add_(0.5)
    assert not torch.allclose(a, policy.head(x, t, enc))


def test_position_anchor_points_at_what_the_policy_sees():
    torch.manual_seed(0)
    policy = fitted(make_policy("flow_actor", "debug", instructions=INSTRUCTIONS, position_anchor=True))
    batch = synthetic_batch(policy)
    loss, _ = policy.compute_loss(batch)
    loss.backward()
    assert torch.isfinite(loss) and policy.anchor_q.weight.grad.abs().sum() > 0
    # with no offset and no preference (uniform attention), the position is the mean of the candidate points,
    # exactly: the last Euler step lands on the predicted clean position
    policy.eval()
    with torch.no_grad():
        policy.pos_out[-1].weight.zero_()
        policy.pos_out[-1].bias.zero_()
        policy.anchor_q.weight.zero_()
        policy.anchor_q.bias.zero_()
    enc = policy.encode(batch)
    assert enc["anchor_keys"].shape[1] == enc["scene"].shape[1] + 2 * policy.config.nhist
    mean = policy._unnorm(enc["anchor_xyz"].mean(1))  # (B, 3), metres
    out = policy.predict(batch, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(out[:, 0, :, :3], mean[:, None].expand(-1, 2, -1), atol=1e-5, rtol=1e-5)
    plain = fitted(make_policy("flow_actor", "debug", instructions=INSTRUCTIONS))
    assert "anchor_keys" not in plain.encode(batch)


def test_pointing_records_the_last_steps_anchor_and_position_and_changes_no_prediction():
    torch.manual_seed(0)
    policy = fitted(make_policy("flow_actor", "debug", instructions=INSTRUCTIONS, position_anchor=True)).eval()
    batch = synthetic_batch(policy)
    plain = policy.predict(batch, generator=torch.Generator().manual_seed(3))
    with policy.pointing() as pointed:
        out = policy.predict(batch, generator=torch.Generator().manual_seed(3))
        assert set(pointed) == {"anchor", "position"} and pointed["anchor"].shape == (len(out), 2, 3)
        torch.testing.assert_close(out, plain, atol=0, rtol=0)  # recording changes nothing
        # the last Euler step lands on the clean position the last step predicts: the one recorded
        torch.testing.assert_close(pointed["position"], out[:, 0, :, :3], atol=1e-5, rtol=1e-5)
        assert (pointed["position"] - pointed["anchor"]).abs().max() > 0  # an offset is added
        with torch.no_grad():  # without an offset the position is the anchor
            policy.pos_out[-1].weight.zero_()
            policy.pos_out[-1].bias.zero_()
        policy.predict(batch)
        torch.testing.assert_close(pointed["position"], pointed["anchor"])
    assert policy._pointing is None  # nothing is recorded after the block
    plain_policy = fitted(make_policy("flow_actor", "debug", instructions=INSTRUCTIONS))
    with pytest.raises(ValueError, match="position_anchor is off"), plain_policy.pointing():
        pass


def test_proprio_context_puts_the_proprio_tokens_beside_the_scene_with_the_same_weights():
    torch.manual_seed(0)
    plain = fitted(make_policy("flow_actor", "debug", instructions=INSTRUCTIONS)).eval()
    ctx = fitted(make_policy("flow_actor", "debug", instructions=INSTRUCTIONS, proprio_context=True)).eval()
    with torch.no_grad():  # weights away from their initial values (zero-initialised outputs hide the context)
        for param in plain.parameters():
            param.add_(0.05 * torch.randn_like(param))
    ctx.load_state_dict(plain.state_dict())  # no parameter of its own: the same weights fit both
    batch = synthetic_batch(plain)
    n_scene = plain.encode(batch)["scene"].shape[1]
    k_plain, k_ctx = plain.encode(batch)["scene_kv"][0][0], ctx.encode(batch)["scene_kv"][0][0]
    assert k_ctx.shape[-2] == k_plain.shape[-2] + 2 * plain.config.nhist and k_plain.shape[-2] == n_scene
    with torch.no_grad():
        a = plain.predict(batch, generator=torch.Generator().manual_seed(1))
        b = ctx.predict(batch, generator=torch.Generator().manual_seed(1))
    assert not torch.allclose(a, b)  # the trajectory now attends to the proprioception tokens too
    loss, _ = ctx.train().compute_loss(batch)
    loss.backward()
    assert torch.isfinite(loss)


def test_bad_configs_and_inputs_are_refused():
    with pytest.raises(ValueError, match="biroad_placement"):
        make_policy("flow_actor", "debug", biroad="biroad", biroad_placement="everywhere")
    with pytest.raises(ValueError, match="biroad must be"):
        make_policy("flow_actor", "debug", biroad="yes")
    with pytest.raises(KeyError, match="Did you mean 'flow_actor'"):
        get_policy("flow_actr")
    with pytest.raises(KeyError, match="no preset"):
        make_policy("flow_actor", "huge")
    policy = make_policy("flow_actor", "debug", instructions=INSTRUCTIONS)
    with pytest.raises(RuntimeError, match="normaliser"):
        policy.predict(synthetic_batch(policy))
    fitted(policy)
    bad = synthetic_batch(policy)
    bad["rgb"] = bad["rgb"][:, :2]
    with pytest.raises(ValueError, match="expected rgb of shape"):
        policy.predict(bad)
    with pytest.raises(ValueError, match="registered already"):
        register_policy("flow_actor", config=object, presets=PRESETS3, train_defaults=TRAIN_DEFAULTS)(type(policy))


def test_inference_settings_change_how_it_predicts_and_nothing_else():
    policy = fitted(make_policy("flow_actor", "debug", instructions=INSTRUCTIONS)).eval()
    obs = synthetic_batch(policy)
    weights = {k: v.clone() for k, v in policy.state_dict().items()}

    def predict(seed):
        return policy.predict(obs, generator=torch.Generator().manual_seed(seed))

    assert not torch.equal(predict(1), predict(2))  # the flow starts from noise
    assert with_inference(policy, {"flow_noise": 0.0}) is policy and policy.config.flow_noise == 0.0
    assert torch.equal(predict(1), predict(2))  # from the prior's mean: the noise no longer matters
    with_inference(policy, {"flow_steps": 4, "flow_noise": 0.5})
    assert (policy.config.flow_steps, policy.config.flow_noise) == (4, 0.5)
    assert not torch.equal(predict(1), predict(2))
    assert all(torch.equal(weights[k], v) for k, v in policy.state_dict().items())
    assert with_inference(policy, None) is policy and with_inference(policy, {}) is policy
    # the cpu preset starts from the prior's mean (docs/results/flow_noise.md); paper is 3DFA's sampler
    assert make_policy("flow_actor", "cpu").config.flow_noise == 0.0
    assert make_policy("flow_actor", "paper").config.flow_noise == 1.0

    with pytest.raises(ValueError, match=r"only the inference settings .*flow_steps, flow_noise.*embedding_dim"):
        with_inference(policy, {"embedding_dim": 8})
    with pytest.raises(ValueError, match="flow_noise must be 0 or more"):
        with_inference(policy, {"flow_noise": -1.0})
    with pytest.raises(ValueError, match="flow_steps must be a whole number of at least 1"):
        with_inference(policy, {"flow_steps": 0})
    for steps in (2.5, "many"):  # the wrong kind, refused before the config is built
        with pytest.raises(ValueError, match="'flow_steps' takes a whole number"):
            with_inference(policy, {"flow_steps": steps})
    assert (policy.config.flow_steps, policy.config.flow_noise) == (4, 0.5)  # a refused setting changes nothing
    with pytest.raises(ValueError, match="not fields of"):
        register_policy(
            "another",
            config=type(policy.config),
            presets=PRESETS3,
            train_defaults=TRAIN_DEFAULTS,
            inference_fields=("speed",),
        )(type(policy))


PRESETS3 = {"debug": 0, "cpu": 0, "paper": 0}


# -- building blocks ------------------------------------------------------------------------------


def test_training_keeps_each_observations_scene_samples_and_they_are_the_same():
    torch.manual_seed(0)
    policy = fitted(make_policy("flow_actor", "debug", instructions=INSTRUCTIONS))
    batch = synthetic_batch(policy, b=3)
    want = policy.eval().encode(batch)["fps_xyz"]
    assert len(policy._fps_cache) == 0  # evaluation keeps nothing
    policy.train()
    assert torch.equal(policy.encode(batch)["fps_xyz"], want) and len(policy._fps_cache) == 3
    policy._fps_cache.entries = {k: torch.zeros_like(v) for k, v in policy._fps_cache.entries.items()}
    assert torch.equal(policy.encode(batch)["fps_xyz"][:, 0], policy.encode(batch)["scene_xyz"][:, 0])  # cached


def test_the_per_observation_cache_computes_only_new_rows_and_keeps_to_its_size():
    from biroad.policies.common.geometry import PerObservationCache

    calls = []

    def fn(x):
        calls.append(x.shape[0])
        return x.sum(-1)

    cache = PerObservationCache(1)
    x = torch.randn(4, 3)
    assert torch.equal(cache(fn, x), x.sum(-1)) and calls == [4] and len(cache) == 4
    y = torch.cat([x[2:], torch.randn(1, 3)])
    assert torch.equal(cache(fn, y), y.sum(-1)) and calls == [4, 1]
    assert torch.equal(cache(fn, x, extra=b"other"), x.sum(-1)) and calls == [4, 1, 4]  # another key
    small = PerObservationCache(0)
    small(fn, x)
    assert len(small) == 0 and torch.equal(small(fn, x), x.sum(-1))  # no room: computed every time


def test_rotary_angles_and_rotations_are_the_broadcast_formulas_bit_for_bit():
    from biroad.policies.common.attention import Rotary3D

    torch.manual_seed(0)
    for head_dim, heads in ((12, 5), (15, 8)):  # cpu; paper (3 dims of each head left as they are)
        rot = Rotary3D(head_dim, heads)
        pos = torch.randn(2, 9, 3) * 3
        cos, sin = rot.angles(pos)
        a = (pos[:, :, None, :, None] * rot.freqs[None, None, :, None, :]).flatten(-2)
        assert torch.equal(cos, a.cos()) and torch.equal(sin, a.sin())
        x = torch.randn(2, 9, 2 * heads * head_dim).chunk(2, -1)[0].view(2, 9, heads, head_dim)  # a strided view
        h = rot.rotated // 2
        x1, x2, rest = x[..., :h], x[..., h : 2 * h], x[..., 2 * h :]
        want = torch.cat([x1 * cos - x2 * sin, x1 * sin + x2 * cos, rest], dim=-1)
        assert torch.equal(rot.rotate(x, cos, sin), want)


def test_rotary_attention_depends_on_relative_positions_only():
    torch.manual_seed(0)
    for cross in (False, True):
        block = AttentionBlock(24, 2, cross=cross, rotary=True).eval()
        x, ctx = torch.randn(2, 5, 24), torch.randn(2, 7, 24)
        pos, cpos = torch.randn(2, 5, 3), torch.randn(2, 7, 3)
        shift = torch.tensor([0.3, -1.2, 0.7])
        kw = {"ctx": ctx, "ctx_pos": cpos} if cross else {}
        kw_s = {"ctx": ctx, "ctx_pos": cpos + shift} if cross else {}
        a = block(x, pos=pos, **kw)
        b = block(x, pos=pos + shift, **kw_s)
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)
        c = block(x, pos=pos * 1.5, **kw)  # not invariant to scaling: positions matter
        assert not torch.allclose(a, c, atol=1e-3)
        if cross:  # keys and values computed once give the same numbers
            torch.testing.assert_close(block(x, pos=pos, ctx_kv=block.context(ctx, cpos)), a, rtol=0, atol=0)
            with pytest.raises(ValueError, match="token positions"):
                block.context(ctx)
            with pytest.raises(ValueError, match="needs ctx"):
                block(x, pos=pos)
        else:
            with pytest.raises(ValueError, match="only a cross-attention block"):
                block.context(ctx, cpos)


def test_depth_to_pcd_matches_the_simulator():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 2.0, (4, 6)).astype(np.float32)
    k = np.array([[5.0, 0, 2.5], [0, 5.0, 1.5], [0, 0, 1]])
    e = np.eye(4)
    e[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    e[:3, 3] = [0.1, 0.2, 0.3]
    ref = depth_to_points(depth, k, e)
    got = depth_to_pcd(
        torch.from_numpy(depth)[None, None],
        torch.from_numpy(k).float()[None, None],
        torch.from_numpy(e).float()[None, None],
    )[0, 0]
    np.testing.assert_allclose(got.numpy(), ref, atol=1e-5)


def test_depth_to_pcd_with_a_stride_gives_the_patch_centres_exactly():
    g = torch.Generator().manual_seed(0)
    depth = torch.rand(2, 3, 16, 24, generator=g) + 0.5
    k = torch.tensor([[20.0, 0, 11.5], [0, 20.0, 7.5], [0, 0, 1]]).expand(2, 3, 3, 3)
    e = torch.eye(4).repeat(2, 3, 1, 1)
    e[..., :3, 3] = torch.rand(2, 3, 3, generator=g)
    full = depth_to_pcd(depth, k, e)
    for s in (2, 4, 8):
        torch.testing.assert_close(depth_to_pcd(depth, k, e, s), full[..., s // 2 :: s, s // 2 :: s], rtol=0, atol=0)
    assert depth_to_pcd(depth, k, e, 8).shape == (2, 3, 3, 2, 3)


def test_rotation_6d_round_trip():
    q = torch.nn.functional.normalize(torch.randn(100, 4), dim=-1)
    back = sixd_to_quat(quat_to_6d(q))
    assert ((back * q).sum(-1).abs() > 1 - 1e-5).all()
    assert (back[..., 3] >= 0).all()


def test_farthest_point_sampling():
    pts = torch.cat([torch.zeros(50, 3), torch.eye(3), -torch.eye(3)])[None].repeat(2, 1, 1)
    idx = farthest_point_sampling(pts, 7)
    assert idx.shape == (2, 7)
    chosen = pts[0, idx[0]]
    assert (chosen.norm(dim=-1) > 0.5).sum() == 6  # the six far points are all taken
    torch.testing.assert_close(idx, farthest_point_sampling(pts, 7))
    assert farthest_point_sampling(pts, 100).shape == (2, pts.shape[1])


def test_tokenizer():
    tok = Tokenizer(build_vocab(INSTRUCTIONS), max_len=8)
    ids, pad = tok(["Pick up the PLATE!", "juggle"])
    assert ids.shape == (2, 8) and pad[0].sum() == 4
    assert ids[1, 0] == tok.index["<unk>"]


def test_the_flow_mirror_is_the_keypose_mirror_in_the_flows_coordinates():
    from biroad.data.augment import mirror_poses

    policy = make_policy("flow_actor", "debug", instructions=INSTRUCTIONS)
    policy.fit_normalizer({"pos_min": torch.tensor([0.2, -0.4, 0.75]), "pos_max": torch.tensor([0.8, 0.6, 1.3])})
    a = synthetic_batch(policy, b=6)["action"][:, 0].float()
    x = policy._target(a)
    mirrored = policy._target(torch.from_numpy(mirror_poses(a.numpy())))
    torch.testing.assert_close(policy.mirror_flow(x), mirrored, atol=1e-6, rtol=0)
    torch.testing.assert_close(policy.mirror_flow(policy.mirror_flow(x)), x)  # an involution
    v = torch.randn(6, 2, 9)  # a velocity is a difference of points: the offset drops out
    torch.testing.assert_close(
        policy.mirror_flow(x + v) - policy.mirror_flow(x), policy.mirror_flow(v, velocity=True), atol=1e-6, rtol=0
    )


@pytest.mark.slow
def test_mirror_consistency_trains_and_is_refused_where_a_policy_has_none(tiny_store, tmp_path):
    import json

    from biroad.data import store_path
    from biroad.train import TrainConfig, train

    cfg = TrainConfig(data=str(store_path(tiny_store, "train")), out=str(tmp_path / "r"), preset="debug",
                      composition="3_3", steps=2, batch_size=4, progress=False, mirror_consistency=0.5,
                      log_every=1)  # fmt: skip
    run = train(cfg)
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert any("train/loss/mirror_consistency" in r for r in rows)
    assert json.loads((run / "config.json").read_text())["method"] == "3DFA + mirror-consistency loss"
    with pytest.raises(ValueError, match="no mirror-consistency loss"):
        train(TrainConfig(**{**cfg.__dict__, "out": str(tmp_path / "p"), "policy": "pi0"}))
