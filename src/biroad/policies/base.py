"""The policy contract and the registry.

A policy is an ``nn.Module`` built from a frozen config dataclass (saved with every checkpoint) with
two methods:

* ``compute_loss(batch) -> (loss, info)`` — the training loss of a batch of keypose rows;
* ``predict(obs, generator=None) -> (B, 2, 8)`` — the next keypose per arm (left, right):
  ``[x, y, z, qx, qy, qz, qw, gripper_open]``, world frame.

``loss_and_predict(batch, generator=None)`` gives both for one batch (validation needs both); by default it
calls the two, and a policy whose two share work (encoding the observation) overrides it with the same results.

Batches and observations are dicts of tensors with a leading batch axis, keys as in ``biroad.data``:
``rgb`` ``(B, ncam, 3, H, W)`` uint8, ``depth`` ``(B, ncam, H, W)``, ``intrinsics`` ``(B, ncam, 3, 3)``,
``extrinsics`` ``(B, ncam, 4, 4)``, ``proprio`` ``(B, nhist, 2, 8)``, ``instruction`` (a list of B
strings); training batches add ``action`` ``(B, 1, 2, 8)``. Before training, ``fit_normalizer(stats)``
sets the workspace bounds from the training data; they are part of the state dict.

Register a policy with ``@register_policy(name, config=ConfigClass, presets={...})``; a preset is a
function ``(**overrides) -> config``. ``inference_fields=(...)`` names the config fields that change only
how a trained policy predicts (such as a flow's number of steps), which evaluation may set
(``biroad eval --set``, ``with_inference``); every other field is the trained architecture.
"""

from __future__ import annotations

import dataclasses
import difflib
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import torch
from torch import nn

__all__ = ["Policy", "PolicyEntry", "get_policy", "list_policies", "make_policy", "register_policy", "with_inference"]


class Policy(nn.Module, ABC):
    """Base class of every policy; see the module docstring."""

    name: ClassVar[str] = ""

    def __init__(self, config: Any) -> None:
        super().__init__()
        self.config = config

    @abstractmethod
    def compute_loss(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, float]]: ...

    def forward(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """The training loss (so DDP's gradient hooks see the call)."""
        return self.compute_loss(batch)

    @abstractmethod
    def predict(self, obs: Mapping[str, Any], generator: torch.Generator | None = None) -> torch.Tensor: ...

    @torch.no_grad()
    def loss_and_predict(
        self, batch: Mapping[str, Any], generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, dict[str, float], torch.Tensor]:
        """``compute_loss(batch)`` then ``predict(batch, generator)`` without gradients (validation): the loss, its
        info and the predicted keyposes. An override returns the same, drawing from ``batch["generator"]`` and then
        from ``generator``."""
        loss, info = self.compute_loss(batch)
        return loss, info, self.predict(batch, generator=generator)

    @abstractmethod
    def fit_normalizer(self, stats: Mapping[str, torch.Tensor]) -> None: ...

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self.config.cameras)

    @property
    def image_size(self) -> int:
        return int(self.config.image_size)

    @property
    def nhist(self) -> int:
        return int(self.config.nhist)


@dataclasses.dataclass(frozen=True)
class PolicyEntry:
    name: str
    policy: type[Policy]
    config: type
    presets: Mapping[str, Callable[..., Any]]
    inference_fields: tuple[str, ...] = ()


_REGISTRY: dict[str, PolicyEntry] = {}


def register_policy(
    name: str, *, config: type, presets: Mapping[str, Callable[..., Any]], inference_fields: tuple[str, ...] = ()
):
    """Class decorator registering a policy, its config class and its presets."""

    def deco(cls: type[Policy]) -> type[Policy]:
        if name in _REGISTRY:
            raise ValueError(f"a policy named {name!r} is registered already")
        for required in ("debug", "cpu", "paper"):
            if required not in presets:
                raise ValueError(f"policy {name!r} must offer the presets debug, cpu and paper")
        fields = {f.name for f in dataclasses.fields(config)}
        unknown = sorted(set(inference_fields) - fields)
        if unknown:
            raise ValueError(f"inference_fields {unknown} of policy {name!r} are not fields of {config.__name__}")
        cls.name = name
        _REGISTRY[name] = PolicyEntry(name, cls, config, dict(presets), tuple(inference_fields))
        return cls

    return deco


def _load_builtin() -> None:
    from biroad.policies import flow_actor  # noqa: F401  (registers)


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


def make_policy(name: str, preset: str = "cpu", **overrides: Any) -> Policy:
    """Build policy ``name`` from one of its presets, with field overrides."""
    entry = get_policy(name)
    if preset not in entry.presets:
        raise KeyError(f"policy {name!r} has no preset {preset!r}; presets: {', '.join(entry.presets)}")
    return entry.policy(entry.presets[preset](**overrides))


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
    try:
        return dataclasses.replace(config, **settings)
    except (TypeError, ValueError) as e:
        raise ValueError(f"inference settings {dict(settings)} of {name!r}: {e}") from None


def with_inference(policy: Policy, settings: Mapping[str, Any] | None) -> Policy:
    """Set inference-time config fields of a built policy (``inference_config``). Returns the policy."""
    policy.config = inference_config(policy.name, policy.config, settings)
    return policy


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
