"""The BiRoAD module: symmetric--antisymmetric residual updates of paired arm features.

Paper: "BiRoAD" (Method, Symmetric--Antisymmetric Role Decomposition). For paired left/right features
``f_L, f_R`` (arm axis of size 2 at position -2, index 0 = left, 1 = right)::

    m   = (f_L + f_R) / 2                  # swap-invariant
    d   = (f_L - f_R) / 2                  # flips sign under a swap
    z_S = phi_S(m)                         # symmetric branch (shared coordination)
    z_A = (phi_A(d) - phi_A(-d)) / 2       # odd in d: antisymmetric branch (role differences)
    Δf_L = W_S z_S + W_A z_A
    Δf_R = W_S z_S - W_A z_A
    out  = f + Δf  (mode="residual")  or  Δf  (mode="direct")

Swapping the arms therefore swaps the output (exchange equivariance), exactly, as long as ``W_A`` has
no bias. ``antisym_bias=True`` gives ``W_A`` a bias as the paper's released code does; that adds a
constant ``+b`` to the left arm and ``-b`` to the right arm and breaks the equivariance. It exists to
reproduce the release, not as a recommended setting.

The odd part of the two-layer MLP ``phi_A(x) = W2 relu(W1 x + b1) + b2`` costs one first-layer product:
``phi_A(d) - phi_A(-d) = W2 [relu(W1 d + b1) - relu(b1 - W1 d)]``. The output bias ``b2`` cancels, so
``phi_A`` is built without it (it could never be trained). ``fused=False`` evaluates the MLP twice
instead, as the release does; both give the same numbers.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "BRANCH_KEYS",
    "BiRoAD",
    "PairedMLP",
    "activation_ratios",
    "swap_arms",
]

Mode = Literal["residual", "direct"]
MODES: tuple[str, ...] = ("residual", "direct")

# Keys of the ``branches`` dict returned by ``BiRoAD.forward(x, return_branches=True)``.
SYM_UPDATE = "sym_update"  # W_S z_S, (..., dim): the common update of both arms
ANTI_UPDATE = "anti_update"  # W_A z_A, (..., dim): added to the left arm, subtracted from the right
Z_SYM = "z_sym"  # z_S = phi_S(m), (..., dim)
Z_ANTI = "z_anti"  # z_A = (phi_A(d) - phi_A(-d)) / 2, (..., dim)
MEAN = "mean"  # m, (..., dim)
DIFF = "diff"  # d, (..., dim)
BRANCH_KEYS: tuple[str, ...] = (SYM_UPDATE, ANTI_UPDATE, Z_SYM, Z_ANTI, MEAN, DIFF)


def swap_arms(x: torch.Tensor) -> torch.Tensor:
    """Exchange the left and right arm of a paired tensor ``(..., 2, D)``."""
    _check_paired(x, None, "swap_arms")
    return x.flip(-2)


def _check_paired(x: torch.Tensor, dim: int | None, who: str) -> None:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{who}: expected a torch.Tensor of shape (..., 2, dim), got {type(x).__name__}")
    want = f"(..., 2, {dim})" if dim is not None else "(..., 2, D)"
    if x.dim() < 2:
        raise ValueError(
            f"{who}: expected a tensor of shape {want} with at least 2 dims (arm axis second to "
            f"last, index 0 = left, 1 = right), got shape {tuple(x.shape)}"
        )
    if x.shape[-2] != 2:
        raise ValueError(
            f"{who}: expected the arm axis (second to last) to have size 2, got shape "
            f"{tuple(x.shape)}; put the arm axis at position -2, e.g. x.transpose(...)"
        )
    if dim is not None and x.shape[-1] != dim:
        raise ValueError(f"{who}: expected feature size {dim} in the last dim, got shape {tuple(x.shape)}")


def _check_mode(mode: str) -> None:
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")


class _TwoLayerMLP(nn.Module):
    """Linear–ReLU–Linear, ``dim -> hidden -> dim``; ``out_bias=False`` drops the output bias."""

    def __init__(self, dim: int, hidden: int, *, out_bias: bool = True) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim, bias=out_bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.relu(self.fc1(x)))

    def odd_part(self, x: torch.Tensor) -> torch.Tensor:
        """``(phi(x) - phi(-x)) / 2`` with a single first-layer product."""
        u = F.linear(x, self.fc1.weight)  # W1 x, no bias
        b1 = self.fc1.bias
        return 0.5 * F.linear(F.relu(u + b1) - F.relu(b1 - u), self.fc2.weight)


class BiRoAD(nn.Module):
    """Symmetric--antisymmetric residual decomposition of paired arm features.

    Args:
        dim: feature size ``D`` of each arm.
        hidden_dim: hidden width of ``phi_S`` and ``phi_A`` (default ``dim``).
        mode: ``"residual"`` returns ``f + Δf``; ``"direct"`` returns ``Δf`` (the paper's ablation).
        antisym_bias: give ``W_A`` a bias, as the paper's released code does. Off by default because
            it breaks exact exchange equivariance.
        fused: compute the odd branch with one first-layer product (default) instead of two MLP calls.

    Shapes:
        ``x``: ``(..., 2, D)``, any leading dims, arm axis second to last (0 = left, 1 = right).
        Output: same shape as ``x``.
    """

    def __init__(
        self,
        dim: int,
        *,
        hidden_dim: int | None = None,
        mode: Mode = "residual",
        antisym_bias: bool = False,
        fused: bool = True,
    ) -> None:
        super().__init__()
        if not isinstance(dim, int) or dim < 1:
            raise ValueError(f"dim must be a positive int, got {dim!r}")
        hidden = dim if hidden_dim is None else hidden_dim
        if not isinstance(hidden, int) or hidden < 1:
            raise ValueError(f"hidden_dim must be a positive int or None, got {hidden_dim!r}")
        _check_mode(mode)
        self.dim = dim
        self.hidden_dim = hidden
        self.mode = mode
        self.antisym_bias = antisym_bias
        self.fused = fused
        self.phi_s = _TwoLayerMLP(dim, hidden)
        # phi_A's output bias cancels in phi_A(d) - phi_A(-d): it could never receive a gradient
        # (and would be an unused parameter under DDP), so it is left out.
        self.phi_a = _TwoLayerMLP(dim, hidden, out_bias=False)
        self.w_s = nn.Linear(dim, dim, bias=True)
        self.w_a = nn.Linear(dim, dim, bias=antisym_bias)

    def extra_repr(self) -> str:
        return (
            f"dim={self.dim}, hidden_dim={self.hidden_dim}, mode={self.mode!r}, "
            f"antisym_bias={self.antisym_bias}, fused={self.fused}"
        )

    def forward(
        self, x: torch.Tensor, *, return_branches: bool = False
    ) -> torch.Tensor | tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Apply the update.

        Returns ``out`` of the shape of ``x``, or ``(out, branches)`` with ``return_branches=True``;
        ``branches`` maps the names in ``BRANCH_KEYS`` to tensors of shape ``(..., D)``.
        """
        _check_paired(x, self.dim, "BiRoAD")
        f_l, f_r = x.unbind(-2)  # (..., D) each
        m = 0.5 * (f_l + f_r)
        d = 0.5 * (f_l - f_r)
        z_s = self.phi_s(m)
        z_a = self.phi_a.odd_part(d) if self.fused else 0.5 * (self.phi_a(d) - self.phi_a(-d))
        sym = self.w_s(z_s)
        anti = self.w_a(z_a)
        delta = torch.stack((sym + anti, sym - anti), dim=-2)  # (..., 2, D)
        out = x + delta if self.mode == "residual" else delta
        if not return_branches:
            return out
        branches = {SYM_UPDATE: sym, ANTI_UPDATE: anti, Z_SYM: z_s, Z_ANTI: z_a, MEAN: m, DIFF: d}
        return out, branches


def _paired_mlp_width(dim: int, hidden_dim: int | None) -> int:
    """Hidden width that gives ``PairedMLP`` the parameter count of ``BiRoAD(dim, hidden_dim)``."""
    h = dim if hidden_dim is None else hidden_dim
    # phi_S (with output bias), phi_A (without), W_S (with bias), W_A (without)
    target = (2 * dim * h + h + dim) + (2 * dim * h + h) + (dim * dim + dim) + dim * dim
    # PairedMLP: Linear(2D, H) + Linear(H, 2D) has 4 D H + H + 2 D parameters.
    return max(1, round((target - 2 * dim) / (4 * dim + 1)))


class PairedMLP(nn.Module):
    """The paper's "Param.-matched MLP" ablation: an unconstrained MLP on the concatenated pair.

    ``[f_L ‖ f_R] -> Linear(2D, W) -> ReLU -> Linear(W, 2D) -> (Δf_L, Δf_R)``, with ``W`` chosen so the
    parameter count matches ``BiRoAD(dim, hidden_dim=hidden_dim)`` (within 2% for ``dim >= 16``). It
    sees the same inputs as BiRoAD but has no exchange structure, so it is not swap-equivariant.

    Args:
        dim: feature size ``D`` of each arm.
        hidden_dim: the ``hidden_dim`` of the BiRoAD module to match (default ``dim``).
        mode: ``"residual"`` or ``"direct"``, as for ``BiRoAD``.
        width: override the derived hidden width (then parameters are no longer matched).
    """

    def __init__(
        self,
        dim: int,
        *,
        hidden_dim: int | None = None,
        mode: Mode = "residual",
        width: int | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(dim, int) or dim < 1:
            raise ValueError(f"dim must be a positive int, got {dim!r}")
        _check_mode(mode)
        self.dim = dim
        self.mode = mode
        self.width = _paired_mlp_width(dim, hidden_dim) if width is None else width
        self.fc1 = nn.Linear(2 * dim, self.width)
        self.fc2 = nn.Linear(self.width, 2 * dim)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, width={self.width}, mode={self.mode!r}"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x``: ``(..., 2, D)`` -> same shape."""
        _check_paired(x, self.dim, "PairedMLP")
        pair = x.flatten(-2)  # (..., 2D), left then right
        delta = self.fc2(F.relu(self.fc1(pair))).unflatten(-1, (2, self.dim))  # (..., 2, D)
        return x + delta if self.mode == "residual" else delta


def activation_ratios(x: torch.Tensor, branches: dict[str, torch.Tensor]) -> dict[str, float]:
    """The paper's branch activation ratios for one batch.

    ``alpha_S = mean ||W_S z_S|| / mean ||f||`` and ``alpha_A = mean ||W_A z_A|| / mean ||f||``, with
    L2 norms over the feature dim, means over all leading positions (and, for ``f``, both arms).

    Args:
        x: the module input ``(..., 2, D)``.
        branches: the dict returned with ``return_branches=True`` for that input.
    """
    _check_paired(x, None, "activation_ratios")
    ref = x.detach().float().norm(dim=-1).mean()
    if ref == 0:
        raise ValueError("activation_ratios: the input features are all zero; the ratio is undefined")
    return {
        "alpha_s": float(branches[SYM_UPDATE].detach().float().norm(dim=-1).mean() / ref),
        "alpha_a": float(branches[ANTI_UPDATE].detach().float().norm(dim=-1).mean() / ref),
    }
