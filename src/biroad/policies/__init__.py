"""Policies: the contract, the registry, the built-in policies and the shipped pretrained checkpoints."""

from biroad.policies.base import Policy, get_policy, list_policies, make_policy, register_policy, with_inference
from biroad.policies.pretrained import list_pretrained, load_pretrained

__all__ = [
    "Policy",
    "get_policy",
    "list_policies",
    "list_pretrained",
    "load_pretrained",
    "make_policy",
    "register_policy",
    "with_inference",
]
