"""Neural-network building blocks: the BiRoAD module, its ablations and strict weights I/O (torch only)."""

from biroad.nn.biroad import BRANCH_KEYS, BiRoAD, PairedMLP, activation_ratios, swap_arms
from biroad.nn.weights import WeightsError, load_weights, save_weights

__all__ = [
    "BRANCH_KEYS",
    "BiRoAD",
    "PairedMLP",
    "WeightsError",
    "activation_ratios",
    "load_weights",
    "save_weights",
    "swap_arms",
]
