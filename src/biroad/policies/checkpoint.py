"""A saved policy: its config and weights in a folder, rebuilt exactly or refused.

A checkpoint folder holds ``policy.json`` (``{"policy": name, "config": {...}}``: enough to rebuild the exact
architecture), ``model.safetensors`` (the weights) and, when training kept an EMA of the weights,
``ema.safetensors``; the trainer adds its own files beside them (``biroad.train.checkpoint``). A run folder
points at its checkpoints with ``best.json`` and ``last.json``.

``path`` may also be ``pretrained:NAME`` (``biroad.policies.pretrained``). ``load_policy(path)`` rebuilds the saved
architecture and loads the weights strictly: a missing or unexpected weight, a shape mismatch or an unknown config
field is refused with a message. ``load_policy(path, inference={"flow_steps": 10})`` also sets inference-time fields
(only those the policy registers as such); ``load_config(path, inference=...)`` gives the same config without
reading weights.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from biroad.nn.weights import WeightsError, load_weights, save_weights
from biroad.policies.base import Policy, config_from_dict, config_to_dict, get_policy, inference_config

__all__ = [
    "EMA_WEIGHTS",
    "POLICY_FILE",
    "WEIGHTS",
    "CheckpointError",
    "load_config",
    "load_policy",
    "resolve_checkpoint",
    "save_policy",
]

POLICY_FILE, WEIGHTS, EMA_WEIGHTS = "policy.json", "model.safetensors", "ema.safetensors"


class CheckpointError(WeightsError):
    """A checkpoint that cannot be loaded as asked; the message says why."""


def save_policy(folder: str | Path, policy: Policy, *, ema: torch.nn.Module | None = None) -> None:
    """Write ``policy.json`` and the weights (and ``ema``'s) into the existing folder ``folder``."""
    folder = Path(folder)
    (folder / POLICY_FILE).write_text(
        json.dumps({"policy": policy.name, "config": config_to_dict(policy.config)}, indent=1)
    )
    save_weights(policy, folder / WEIGHTS)
    if ema is not None:
        save_weights(ema, folder / EMA_WEIGHTS)


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint folder from a folder, a run folder (its best, else last), a pointer file or
    ``pretrained:NAME`` (a shipped checkpoint, its files checked against the manifest)."""
    if str(path).startswith("pretrained:"):
        from biroad.policies.pretrained import resolve_pretrained

        return resolve_pretrained(str(path))
    path = Path(path)
    if (path / POLICY_FILE).is_file():
        return path
    for pointer in (path, path / "best.json", path / "last.json", path.with_suffix(".json")):
        if pointer.is_file() and pointer.suffix == ".json":
            target = pointer.parent / json.loads(pointer.read_text())["path"]
            if (target / POLICY_FILE).is_file():
                return target
            raise CheckpointError(f"{pointer} points to {target}, which holds no checkpoint")
    if path.name in ("best", "last") and (path.parent / f"{path.name}.json").is_file():
        return resolve_checkpoint(path.parent / f"{path.name}.json")
    raise CheckpointError(f"no checkpoint at {path} (expected a checkpoint folder, a run folder or best/last.json)")


def load_config(path: str | Path, *, inference: dict[str, Any] | None = None) -> tuple[str, Any]:
    """The policy name and config a checkpoint was saved with, with the ``inference`` settings given
    (fields the policy registers as inference-time only) set; reads no weights."""
    ckpt = resolve_checkpoint(path)
    spec = json.loads((ckpt / POLICY_FILE).read_text())
    entry = get_policy(spec["policy"])
    try:
        config = config_from_dict(entry.config, spec["config"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{ckpt}: {e}") from e
    return entry.name, inference_config(entry.name, config, inference)


def load_policy(
    path: str | Path,
    *,
    map_location: str | torch.device = "cpu",
    ema: bool = True,
    inference: dict[str, Any] | None = None,
) -> Policy:
    """Rebuild the saved policy exactly and load its weights (the EMA ones if saved and ``ema``), with the
    ``inference`` settings given (``load_config``)."""
    ckpt = resolve_checkpoint(path)
    name, config = load_config(ckpt, inference=inference)
    policy = get_policy(name).policy(config)
    weights = ckpt / (EMA_WEIGHTS if ema and (ckpt / EMA_WEIGHTS).is_file() else WEIGHTS)
    try:
        load_weights(policy, weights, map_location=map_location)
    except WeightsError as e:
        raise CheckpointError(str(e)) from None
    return policy.to(map_location)
