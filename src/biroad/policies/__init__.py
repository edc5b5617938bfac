"""Policies: the contract, the registry and the built-in policies."""

from biroad.policies.base import Policy, get_policy, list_policies, make_policy, register_policy, with_inference

__all__ = ["Policy", "get_policy", "list_policies", "make_policy", "register_policy", "with_inference"]
