"""Neural-network building blocks: the BiRoAD module and its ablations (torch only)."""

from biroad.nn.biroad import BRANCH_KEYS, BiRoAD, PairedMLP, activation_ratios, swap_arms

__all__ = ["BRANCH_KEYS", "BiRoAD", "PairedMLP", "activation_ratios", "swap_arms"]
