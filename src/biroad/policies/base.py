"""The policy contract and the registry.

A policy is an ``nn.Module`` built from a frozen config dataclass (saved with every checkpoint) with
this contract:

* ``compute_loss(batch) -> (loss, info)`` — the training loss of a batch of keypose rows;
* ``predict(obs, generator=None) -> (B, K, 2, 8)`` — the next ``K = action_horizon`` keyposes per arm
  (left, right): ``[x, y, z, qx, qy, qz, qw, gripper_open]``, world frame;
* ``select_action(obs, generator=None) -> (B, 2, 8)`` — the keypose to send now: a chunk of ``K`` is
  predicted when the last one is used up and handed out one keypose per call;
* ``reset()`` — forget the episode so far (the chunk not yet sent); every rollout calls it at the start
  of an episode;
* ``fit_normalizer(stats)`` — set the workspace bounds from the training data before training; they are
  part of the state dict;
* ``load_pretrained()`` — load the local weights file the config names (``backbone_weights``, ``pretrained``)
  when a training run starts; a saved policy never reads it again.

``loss_and_predict(batch, generator=None)`` gives the loss and ``predict`` for one batch (validation needs
both); by default it calls the two, and a policy whose two share work overrides it with the same results.

Batches and observations are dicts of tensors with a leading batch axis, keys as in ``biroad.data``:
``rgb`` ``(B, ncam, 3, H, W)`` uint8, ``depth`` ``(B, ncam, H, W)``, ``intrinsics`` ``(B, ncam, 3, 3)``,
``extrinsics`` ``(B, ncam, 4, 4)``, ``proprio`` ``(B, nhist, 2, 8)``, ``instruction`` (a list of B
strings); training batches add ``action`` ``(B, K, 2, 8)``, the next K keyposes of the row's episode
(padded with its last keypose).

The registry is the one source of per-policy facts: ``@register_policy(name, config=..., presets=...,
display_name=..., train_defaults=...)`` records the name used in tables, each preset's config builder
(``(**overrides) -> config``; presets ``debug``, ``cpu`` and ``paper`` are required), the training defaults
of each preset, the config fields that change only how a trained policy predicts (``inference_fields``,
which evaluation may set: ``biroad eval --set``, ``with_inference``) and whether it reads point clouds.
What a policy needs from the data (``DataSpec``: cameras, image size, history, point cloud, action horizon)
follows from its config. Every config has the fields ``cameras``, ``image_size``, ``nhist`` and
``instructions`` (training sets them from the store); ``action_horizon`` where it predicts more than one
keypose. A config may name its variant for tables with ``label_parts() -> tuple[str, ...]`` and itself with
``label_name()`` (else the display name).
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import torch
from torch import nn

__all__ = [
    "DataSpec",
    "Policy",
    "PolicyEntry",
    "TrainDefaults",
    "get_policy",
    "list_policies",
    "make_policy",
    "policy_label",
    "register_policy",
    "with_inference",
]

REQUIRED_PRESETS: tuple[str, ...] = ("debug", "cpu", "paper")
# config fields every policy has: the trainer sets them from the store it trains on
DATA_FIELDS: tuple[str, ...] = ("cameras", "image_size", "nhist", "instructions")


@dataclasses.dataclass(frozen=True)
class TrainDefaults:
    """The training settings that go with one preset (``biroad train`` uses them unless given)."""

    lr: float  # peak learning rate (AdamW)
    batch_size: int  # per process
    steps: int  # optimiser steps
    warmup_steps: int = 200  # linear warm-up before the cosine decay
    ema_decay: float | None = None  # EMA of the weights (e.g. 0.999); None: no EMA

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class DataSpec:
    """What a policy reads from the data and the simulator."""

    cameras: tuple[str, ...]  # in the store's order
    image_size: int  # pixels per side
    nhist: int  # proprioception history (keyposes)
    action_horizon: int = 1  # K: the next K keyposes are its target and its prediction
    point_cloud: bool = False  # reads the world-frame point cloud (else it may compute one from depth)


class Policy(nn.Module, ABC):
    """Base class of every policy; see the module docstring."""

    name: ClassVar[str] = ""
    point_cloud: ClassVar[bool] = False  # reads the world-frame point cloud (set by ``register_policy``)

    def __init__(self, config: Any) -> None:
        super().__init__()
        self.config = config
        self._chunk: list[torch.Tensor] = []  # keyposes (B, 2, 8) predicted and not yet sent

    @abstractmethod
    def compute_loss(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, float]]: ...

    def forward(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """The training loss (so DDP's gradient hooks see the call)."""
        return self.compute_loss(batch)

    @abstractmethod
    def predict(self, obs: Mapping[str, Any], generator: torch.Generator | None = None) -> torch.Tensor:
        """The next ``action_horizon`` keyposes ``(B, K, 2, 8)``."""

    @torch.no_grad()
    def loss_and_predict(
        self, batch: Mapping[str, Any], generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, dict[str, float], torch.Tensor]:
        """``compute_loss(batch)`` then ``predict(batch, generator)`` without gradients (validation): the loss, its
        info and the predicted keyposes ``(B, K, 2, 8)``. An override returns the same, drawing from
        ``batch["generator"]`` and then from ``generator``."""
        loss, info = self.compute_loss(batch)
        return loss, info, self.predict(batch, generator=generator)

    @abstractmethod
    def fit_normalizer(self, stats: Mapping[str, torch.Tensor]) -> None: ...

    def load_pretrained(self) -> None:
        """Load the pretrained weights the config names, if any (the trainer calls it when a run starts; a saved
        policy is rebuilt from its own weights and never reads the file). Nothing by default."""

    def reset(self) -> None:
        """Start a new episode: drop the keyposes of the last chunk not yet sent."""
        self._chunk = []

    @torch.no_grad()
    def select_action(self, obs: Mapping[str, Any], generator: torch.Generator | None = None) -> torch.Tensor:
        """The keypose ``(B, 2, 8)`` to send now: the next of the current chunk, predicting one (``predict``,
        drawing from ``generator``) when it is used up."""
        if not self._chunk:
            self._chunk = list(self.predict(obs, generator=generator).unbind(1))  # K x (B, 2, 8)
        return self._chunk.pop(0)

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self.config.cameras)

    @property
    def image_size(self) -> int:
        return int(self.config.image_size)

    @property
    def nhist(self) -> int:
        return int(self.config.nhist)

    @property
    def action_horizon(self) -> int:
        return int(getattr(self.config, "action_horizon", 1))

    @property
    def data_spec(self) -> DataSpec:
        """What this policy reads from the data and the simulator."""
        return self.data_spec_of(self.config)

    @classmethod
    def data_spec_of(cls, config: Any) -> DataSpec:
        """What a policy of this class built from ``config`` reads from the data and the simulator."""
        return DataSpec(
            cameras=tuple(config.cameras),
            image_size=int(config.image_size),
            nhist=int(config.nhist),
            action_horizon=int(getattr(config, "action_horizon", 1)),
            point_cloud=cls.point_cloud,
        )


@dataclasses.dataclass(frozen=True)
class PolicyEntry:
    """A registered policy: its class, config class, presets and the facts the rest of biroad needs."""

    name: str
    policy: type[Policy]
    config: type
    presets: Mapping[str, Callable[..., Any]]
    display_name: str  # the method's name in tables ("3DFA")
    train_defaults: Mapping[str, TrainDefaults]  # per preset
    inference_fields: tuple[str, ...] = ()

    def make_config(self, preset: str = "cpu", **overrides: Any) -> Any:
        """The config of ``preset`` with field overrides (no model is built)."""
        if preset not in self.presets:
            raise KeyError(f"policy {self.name!r} has no preset {preset!r}; presets: {', '.join(self.presets)}")
        fields = [f.name for f in dataclasses.fields(self.config)]
        unknown = [k for k in overrides if k not in fields]
        if unknown:
            hints = [
                f"{k!r} (did you mean {m[0]!r}?)" if (m := difflib.get_close_matches(k, fields, n=1)) else repr(k)
                for k in unknown
            ]
            raise ValueError(
                f"policy {self.name!r} has no config fields {', '.join(hints)}; its fields: {', '.join(fields)}"
            )
        check_field_types(self.config, overrides, f"policy {self.name!r}")
        return self.presets[preset](**overrides)

    def training_defaults(self, preset: str) -> TrainDefaults:
        if preset not in self.train_defaults:
            raise KeyError(f"policy {self.name!r} has no preset {preset!r}; presets: {', '.join(self.train_defaults)}")
        return self.train_defaults[preset]

    def data_spec(self, config: Any) -> DataSpec:
        return self.policy.data_spec_of(config)

    def label(self, config: Any) -> str:
        """The method's name in tables: the display name and the config's variant ("3DFA + BiRoAD (late)")."""
        name = config.label_name() if hasattr(config, "label_name") else self.display_name
        parts = config.label_parts() if hasattr(config, "label_parts") else ()
        return " + ".join([name, *parts])


_REGISTRY: dict[str, PolicyEntry] = {}


def register_policy(
    name: str,
    *,
    config: type,
    presets: Mapping[str, Callable[..., Any]],
    train_defaults: Mapping[str, TrainDefaults],
    display_name: str | None = None,
    inference_fields: tuple[str, ...] = (),
    point_cloud: bool = False,
):
    """Class decorator registering a policy with its config class, presets and facts (module docstring)."""

    def deco(cls: type[Policy]) -> type[Policy]:
        if name in _REGISTRY:
            raise ValueError(f"a policy named {name!r} is registered already")
        for table, what in ((presets, "presets"), (train_defaults, "train_defaults")):
            missing = [p for p in REQUIRED_PRESETS if p not in table]
            if missing:
                raise ValueError(
                    f"policy {name!r} must give {what} for {', '.join(REQUIRED_PRESETS)}; missing {missing}"
                )
        if not dataclasses.is_dataclass(config):
            raise TypeError(f"the config of policy {name!r} must be a dataclass, got {config!r}")
        fields = {f.name for f in dataclasses.fields(config)}
        lacking = [f for f in DATA_FIELDS if f not in fields]
        if lacking:
            raise ValueError(f"{config.__name__} of policy {name!r} needs the fields {lacking} (the trainer sets them)")
        unknown = sorted(set(inference_fields) - fields)
        if unknown:
            raise ValueError(f"inference_fields {unknown} of policy {name!r} are not fields of {config.__name__}")
        bad = [p for p, d in train_defaults.items() if not isinstance(d, TrainDefaults)]
        if bad:
            raise TypeError(f"train_defaults of policy {name!r} must be TrainDefaults; presets {bad} are not")
        cls.name, cls.point_cloud = name, point_cloud
        _REGISTRY[name] = PolicyEntry(
            name=name,
            policy=cls,
            config=config,
            presets=dict(presets),
            display_name=display_name or name,
            train_defaults=dict(train_defaults),
            inference_fields=tuple(inference_fields),
        )
        return cls

    return deco


def _load_builtin() -> None:
    from biroad.policies import act, dp3, flow_actor, peract2, pi0  # noqa: F401  (registers)


def list_policies() -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY)


def get_policy(name: str) -> PolicyEntry:
    _load_builtin()
    if name not in _REGISTRY:
        close = difflib.get_close_matches(name, list(_REGISTRY), n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise KeyError(f"unknown policy {name!r}; known policies: {', '.join(sorted(_REGISTRY))}.{hint}")
    return _REGISTRY[name]


def list_presets() -> list[str]:
    """Every preset name any registered policy offers (``debug``, ``cpu``, ``paper`` at least)."""
    return list(dict.fromkeys(p for n in list_policies() for p in get_policy(n).presets))


def make_policy(name: str, preset: str = "cpu", **overrides: Any) -> Policy:
    """Build policy ``name`` from one of its presets, with field overrides."""
    entry = get_policy(name)
    return entry.policy(entry.make_config(preset, **overrides))


def policy_label(name: str, config: Any) -> str:
    """The name of policy ``name`` with ``config`` in tables (``PolicyEntry.label``)."""
    return get_policy(name).label(config)


def inference_config(name: str, config: Any, settings: Mapping[str, Any] | None) -> Any:
    """``config`` of policy ``name`` with the inference-time fields ``settings`` set (``inference_fields`` of
    its registration), such as ``{"flow_steps": 10}``; a field of the trained architecture is refused."""
    if not settings:
        return config
    entry = get_policy(name)
    wrong = sorted(set(settings) - set(entry.inference_fields))
    if wrong:
        allowed = ", ".join(entry.inference_fields) or "none"
        raise ValueError(
            f"evaluation may change only the inference settings of {name!r} ({allowed}); {wrong} "
            "belong to the trained architecture (train another model with 'biroad train --set' to change them)"
        )
    check_field_types(type(config), settings, f"policy {name!r}")
    try:
        return dataclasses.replace(config, **settings)
    except (TypeError, ValueError) as e:
        raise ValueError(f"inference settings {dict(settings)} of {name!r}: {e}") from None


def with_inference(policy: Policy, settings: Mapping[str, Any] | None) -> Policy:
    """Set inference-time config fields of a built policy (``inference_config``). Returns the policy."""
    policy.config = inference_config(policy.name, policy.config, settings)
    return policy


_SPELLING = {bool: "true or false", int: "a whole number", float: "a number", str: "a string"}


def _accepts(hint: Any, value: Any) -> bool | None:
    """Whether ``value`` fits the annotation ``hint``; ``None`` where the check does not judge that type."""
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    origin = typing.get_origin(hint)
    if origin is tuple:
        return isinstance(value, (tuple, list))
    if origin in (typing.Union, types.UnionType):
        verdicts = [value is None if a is type(None) else _accepts(a, value) for a in typing.get_args(hint)]
        return None if None in verdicts else any(verdicts)
    return None


def _kind(hint: Any) -> str:
    """What ``hint`` takes, in words (``int | None``: "a whole number or null")."""
    if hint is type(None):
        return "null"
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return " or ".join(_kind(a) for a in typing.get_args(hint))
    if typing.get_origin(hint) is tuple:
        return "a list"
    return _SPELLING.get(hint, getattr(hint, "__name__", None) or str(hint))


def check_field_types(cls: type, values: Mapping[str, Any], owner: str) -> None:
    """Refuse a config value of the wrong kind before it is set, with the field's type and the spelling that
    works: ``--set`` reads values as JSON, so ``biroad_shared=False`` arrives as the string ``'False'``,
    which is truthy and would otherwise set the field silently."""
    hints = typing.get_type_hints(cls)
    for key, value in values.items():
        hint = hints.get(key)
        if hint is None or _accepts(hint, value) is not False:
            continue
        extra = " (lower case, as JSON spells them)" if hint is bool else ""
        raise ValueError(
            f"{owner}: config field {key!r} takes {_kind(hint)}{extra}, got {value!r} ({type(value).__name__})"
        )


def config_to_dict(config: Any) -> dict[str, Any]:
    out = dataclasses.asdict(config)
    return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}


def config_from_dict(cls: type, data: Mapping[str, Any]) -> Any:
    """Rebuild a config dataclass; unknown or missing fields are refused with their names."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"{cls.__name__} has no fields {unknown}; the checkpoint was written by another version")
    missing = sorted(
        k
        for k, f in fields.items()
        if k not in data and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    )
    if missing:
        raise ValueError(f"{cls.__name__} needs the fields {missing}, missing from the checkpoint config")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})
