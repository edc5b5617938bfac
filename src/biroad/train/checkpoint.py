"""Training checkpoints: a saved policy (``biroad.policies.checkpoint``) plus the training state, written
atomically.

A run folder holds ``checkpoints/step_0000100/`` (one folder per saved step, written under a temporary
name and renamed when complete) and the pointers ``last.json`` and ``best.json`` (replaced atomically).
A checkpoint folder::

    policy.json          {"policy": name, "config": {...}}: enough to rebuild the exact architecture
    model.safetensors    the weights (the EMA weights in ema.safetensors when EMA is on)
    train_state.pt       optimiser, scheduler, RNG and data-order state (tensors and plain Python values
                         only: loaded with torch.load(weights_only=True), never unpickling objects)
    meta.json            step, metrics, the training config

``load_policy`` and ``resolve_checkpoint`` (re-exported here) read the first two.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch

from biroad._io import atomic_write_text, default_mode
from biroad.policies.base import Policy
from biroad.policies.checkpoint import (
    EMA_WEIGHTS,
    POLICY_FILE,
    WEIGHTS,
    CheckpointError,
    load_config,
    load_policy,
    resolve_checkpoint,
    save_policy,
)

__all__ = [
    "EMA_WEIGHTS",
    "META",
    "POLICY_FILE",
    "STATE",
    "WEIGHTS",
    "CheckpointError",
    "load_config",
    "load_policy",
    "load_train_state",
    "resolve_checkpoint",
    "save_checkpoint",
    "set_pointer",
]

STATE, META = "train_state.pt", "meta.json"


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
        save_policy(tmp, policy, ema=ema)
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


def load_train_state(ckpt: Path) -> dict[str, Any]:
    if not (ckpt / STATE).is_file():
        raise CheckpointError(f"{ckpt} holds no training state; it cannot be resumed")
    return torch.load(ckpt / STATE, map_location="cpu", weights_only=True)
