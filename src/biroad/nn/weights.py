"""Weights I/O: a module's state dict to and from a safetensors file, loaded strictly.

A mismatch (a missing or unexpected weight, another shape) is refused with the names of the weights, never
loaded in part: a partial load hides a model that is not the one trained.
"""

from __future__ import annotations

from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

__all__ = ["WeightsError", "cpu_state_dict", "load_weights", "save_weights"]


class WeightsError(ValueError):
    """A weights file that does not fit the module it is loaded into; the message names the weights."""


def cpu_state_dict(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The module's state dict as contiguous CPU tensors (what safetensors writes)."""
    return {k: v.detach().contiguous().cpu() for k, v in module.state_dict().items()}


def save_weights(module: torch.nn.Module, path: str | Path) -> None:
    """Write ``module``'s state dict to the safetensors file ``path``."""
    save_file(cpu_state_dict(module), str(path))


def load_weights(module: torch.nn.Module, path: str | Path, *, map_location: str | torch.device = "cpu") -> None:
    """Load a safetensors file into ``module`` strictly; any mismatch raises ``WeightsError`` naming the weights."""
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
        raise WeightsError(f"{path} does not fit this architecture: {'; '.join(parts)}")
    module.load_state_dict(state, strict=True)
