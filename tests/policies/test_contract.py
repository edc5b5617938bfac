"""The policy contract and the registry, for every registered policy (one parameterised test each)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from biroad.policies import Policy, get_policy, list_policies, make_policy, register_policy
from biroad.policies.base import (
    REQUIRED_PRESETS,
    DataSpec,
    TrainDefaults,
    check_field_types,
    inference_config,
    policy_label,
)
from biroad.policies.checkpoint import load_policy, save_policy
from tests.helpers import INSTRUCTIONS, fitted, synthetic_batch

POLICIES = list_policies()


def test_the_builtin_policies_are_registered():
    assert "flow_actor" in POLICIES


@pytest.mark.parametrize("name", POLICIES)
def test_the_registry_knows_each_policy(name):
    entry = get_policy(name)
    assert entry.display_name and entry.policy.name == name
    assert set(REQUIRED_PRESETS) <= set(entry.presets) and set(REQUIRED_PRESETS) <= set(entry.train_defaults)
    for preset in REQUIRED_PRESETS:
        defaults = entry.training_defaults(preset)
        assert isinstance(defaults, TrainDefaults) and defaults.lr > 0 and defaults.steps > 0
        config = entry.make_config(preset, instructions=INSTRUCTIONS)  # no model is built
        spec = entry.data_spec(config)
        assert isinstance(spec, DataSpec) and spec.action_horizon >= 1 and spec.cameras == tuple(config.cameras)
        assert entry.label(config).startswith(entry.display_name) and policy_label(name, config) == entry.label(config)
    with pytest.raises(KeyError, match="no preset 'huge'"):
        entry.make_config("huge")


@pytest.mark.parametrize("preset", ["debug", "cpu"])
@pytest.mark.parametrize("name", POLICIES)
def test_every_policy_predicts_its_horizon_and_hands_it_out_one_keypose_at_a_time(name, preset, tmp_path):
    torch.manual_seed(0)
    policy = fitted(make_policy(name, preset, instructions=INSTRUCTIONS)).eval()
    k = policy.action_horizon
    assert policy.data_spec == get_policy(name).data_spec(policy.config)
    batch = synthetic_batch(policy)
    assert batch["action"].shape == (2, k, 2, 8)
    loss, info = policy.compute_loss(batch)
    assert torch.isfinite(loss) and all(isinstance(v, float) for v in info.values())
    chunk = policy.predict(batch, generator=torch.Generator().manual_seed(1))
    assert chunk.shape == (2, k, 2, 8) and torch.isfinite(chunk).all()
    torch.testing.assert_close(chunk[..., 3:7].norm(dim=-1), torch.ones(2, k, 2))
    assert set(chunk[..., 7].unique().tolist()) <= {0.0, 1.0}

    # select_action: the chunk, one keypose per call, then a new chunk; reset drops what is left of one
    calls = []
    real = policy.predict
    policy.predict = lambda obs, generator=None: calls.append(1) or real(obs, generator=generator)
    policy.reset()
    sent = [policy.select_action(batch, generator=torch.Generator().manual_seed(1)) for _ in range(k)]
    assert len(calls) == 1 and torch.equal(torch.stack(sent, 1), chunk)
    policy.select_action(batch, generator=torch.Generator().manual_seed(2))
    assert len(calls) == 2
    policy.reset()
    again = policy.select_action(batch, generator=torch.Generator().manual_seed(1))
    assert len(calls) == 3 and torch.equal(again, chunk[:, 0])
    del policy.predict

    # a saved policy is rebuilt exactly
    save_policy(tmp_path, policy)
    back = load_policy(tmp_path).eval()
    assert type(back) is type(policy) and back.config == policy.config
    torch.testing.assert_close(back.predict(batch, generator=torch.Generator().manual_seed(1)), chunk, rtol=0, atol=0)


@dataclasses.dataclass(frozen=True)
class _Config:
    cameras: tuple[str, ...] = ("front",)
    image_size: int = 32
    nhist: int = 3
    instructions: tuple[str, ...] = ()
    action_horizon: int = 4


_DEFAULTS = {p: TrainDefaults(lr=1e-3, batch_size=2, steps=2) for p in REQUIRED_PRESETS}
_PRESETS = {p: _Config for p in REQUIRED_PRESETS}


def test_registration_refuses_what_the_rest_of_biroad_could_not_use():
    class Tiny(Policy):
        def compute_loss(self, batch):
            raise NotImplementedError

        def predict(self, obs, generator=None):
            raise NotImplementedError

        def fit_normalizer(self, stats):
            pass

    with pytest.raises(ValueError, match="registered already"):
        register_policy("flow_actor", config=_Config, presets=_PRESETS, train_defaults=_DEFAULTS)(Tiny)
    with pytest.raises(ValueError, match=r"must give train_defaults for debug, cpu, paper; missing \['paper'\]"):
        register_policy("tiny", config=_Config, presets=_PRESETS, train_defaults={"debug": 0, "cpu": 0})(Tiny)
    with pytest.raises(ValueError, match=r"must give presets .*missing \['debug'\]"):
        register_policy("tiny", config=_Config, presets={"cpu": 0, "paper": 0}, train_defaults=_DEFAULTS)(Tiny)

    @dataclasses.dataclass(frozen=True)
    class NoCameras:
        image_size: int = 32

    with pytest.raises(ValueError, match=r"needs the fields \['cameras', 'nhist', 'instructions'\]"):
        register_policy("tiny", config=NoCameras, presets=_PRESETS, train_defaults=_DEFAULTS)(Tiny)
    with pytest.raises(TypeError, match="must be TrainDefaults"):
        register_policy("tiny", config=_Config, presets=_PRESETS, train_defaults=dict.fromkeys(REQUIRED_PRESETS, "lr"))(
            Tiny
        )
    assert "tiny" not in list_policies()
    # an unregistered policy still says what it reads: the horizon from its config
    assert Tiny(_Config()).data_spec == DataSpec(cameras=("front",), image_size=32, nhist=3, action_horizon=4)


def test_an_unknown_config_field_is_refused_with_the_fields_there_are():
    with pytest.raises(ValueError, match=r"no config fields 'biroad_placement'.*its fields: .*biroad_layers"):
        get_policy("pi0").make_config("debug", biroad_placement="late")
    with pytest.raises(ValueError, match=r"'embeding_dim' \(did you mean 'embedding_dim'\?\)"):
        make_policy("flow_actor", "debug", embeding_dim=8)


@pytest.mark.parametrize("name", POLICIES)
def test_every_preset_value_is_of_its_fields_declared_kind(name):
    entry = get_policy(name)
    for preset in entry.presets:
        config = entry.make_config(preset)
        check_field_types(type(config), {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}, name)


def test_a_config_value_of_the_wrong_kind_is_refused_with_the_spelling_that_works():
    # --set reads JSON: the Python spelling False arrives as the string 'False', which is truthy
    with pytest.raises(ValueError, match=r"'biroad_shared' takes true or false \(lower case.*got 'False' \(str\)"):
        get_policy("flow_actor").make_config("debug", biroad_shared="False")
    with pytest.raises(ValueError, match=r"'embedding_dim' takes a whole number, got 8.5"):
        make_policy("flow_actor", "debug", embedding_dim=8.5)
    config = get_policy("flow_actor").make_config("debug")
    with pytest.raises(ValueError, match=r"'flow_steps' takes a whole number, got '10' \(str\)"):
        inference_config("flow_actor", config, {"flow_steps": "10"})
    with pytest.raises(ValueError, match=r"'flow_noise' takes a number, got True"):
        inference_config("flow_actor", config, {"flow_noise": True})
    with pytest.raises(ValueError, match=r"'biroad_hidden_dim' takes a whole number or null, got '64' \(str\)"):
        get_policy("pi0").make_config("debug", biroad_hidden_dim="64")
    with pytest.raises(ValueError, match=r"'biroad_layers' takes a list or null, got 0 \(int\)"):
        get_policy("pi0").make_config("debug", biroad_layers=0)
    # what fits is taken: a whole number for a float field, None for an optional one, a list for a tuple
    assert inference_config("flow_actor", config, {"flow_noise": 0}).flow_noise == 0
    built = get_policy("pi0").make_config("debug", biroad="biroad", biroad_layers=[0], pretrained=None)
    assert tuple(built.biroad_layers) == (0,)
    assert get_policy("flow_actor").make_config("debug", biroad_shared=False).biroad_shared is False
