"""Checkpoints: safetensors weights + JSON config + training state, written atomically.

A run folder holds ``checkpoints/step_0000100/`` (one folder per saved step, written under a temporary
name and renamed when complete) and the pointers ``last.json`` and ``best.json`` (replaced atomically).
A checkpoint folder::

    policy.json          {"policy": name, "config": {...}}: enough to rebuild the exact architecture
    model.safetensors    the weights (the EMA weights in ema.safetensors when EMA is on)
    train_state.pt       optimiser, scheduler, RNG and data-order state (tensors and plain Python values
                         only: loaded with torch.load(weights_only=True), never unpickling objects)
    meta.json            step, metrics, the training config

``load_policy(path)`` rebuilds the saved architecture and loads the weights strictly: a missing or
unexpected weight, a shape mismatch or an unknown config field is refused with a message.
``load_policy(path, inference={"flow_steps": 10})`` also sets inference-time fields (only those the policy
registers as such); ``load_config(path, inference=...)`` gives the same config without reading weights.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from biroad._io import atomic_write_text, default_mode
from biroad.policies.base import Policy, config_from_dict, config_to_dict, get_policy, inference_config

POLICY_FILE, WEIGHTS, EMA_WEIGHTS, STATE, META = (
    "policy.json",
    "model.safetensors",
    "ema.safetensors",
    "train_state.pt",
    "meta.json",
)


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded as asked; the message says why."""


def _state_dict(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().contiguous().cpu() for k, v in module.state_dict().items()}


def save_checkpoint(
    run_dir: str | Path,
    step: int,
    policy: Policy,
    *,
    ema: torch.nn.Module | None = None,
    train_state: dict[str, Any] | None = None,
    meta: dict[str, Any] | None = None,
) -> Path:
    """Write ``run_dir/checkpoints/step_<step>/`` atomically; returns its path."""
    run_dir = Path(run_dir)
    final = run_dir / "checkpoints" / f"step_{step:07d}"
    if final.exists():
        raise FileExistsError(f"{final} exists; a checkpoint is never overwritten")
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=final.parent))
    try:
        os.chmod(tmp, default_mode(directory=True))
        (tmp / POLICY_FILE).write_text(
            json.dumps({"policy": policy.name, "config": config_to_dict(policy.config)}, indent=1)
        )
        save_file(_state_dict(policy), str(tmp / WEIGHTS))
        if ema is not None:
            save_file(_state_dict(ema), str(tmp / EMA_WEIGHTS))
        if train_state is not None:
            torch.save(train_state, tmp / STATE)
        (tmp / META).write_text(json.dumps({"step": step, **(meta or {})}, indent=1, default=str))
        for f in tmp.iterdir():
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def set_pointer(run_dir: str | Path, name: str, checkpoint: Path, **info: Any) -> None:
    """``last.json`` / ``best.json``: which checkpoint, replaced atomically."""
    run_dir = Path(run_dir)
    atomic_write_text(
        run_dir / f"{name}.json", json.dumps({"path": str(checkpoint.relative_to(run_dir)), **info}, indent=1) + "\n"
    )


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint folder from a folder, a run folder (its best, else last) or a pointer file."""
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
    load_weights(policy, weights, map_location=map_location)
    return policy.to(map_location)


def load_weights(module: torch.nn.Module, path: str | Path, *, map_location: str | torch.device = "cpu") -> None:
    """Load a safetensors file strictly; any mismatch is refused with the names of the weights."""
    state = load_file(str(path), device=str(map_location))
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = sorted(k for k in set(own) & set(state) if own[k].shape != state[k].shape)
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"missing {missing[:5]}{' ...' if len(missing) > 5 else ''}")
        if unexpected:
            parts.append(f"unexpected {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}")
        if shapes:
            parts.append(
                "shape mismatch "
                + ", ".join(f"{k} {tuple(state[k].shape)} vs {tuple(own[k].shape)}" for k in shapes[:5])
            )
        raise CheckpointError(f"{path} does not fit this architecture: {'; '.join(parts)}")
    module.load_state_dict(state, strict=True)


def load_train_state(ckpt: Path) -> dict[str, Any]:
    if not (ckpt / STATE).is_file():
        raise CheckpointError(f"{ckpt} holds no training state; it cannot be resumed")
    return torch.load(ckpt / STATE, map_location="cpu", weights_only=True)
