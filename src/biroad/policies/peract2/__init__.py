"""A PerAct2-style baseline: a voxel Perceiver with one latent half per arm, trained per task."""

from biroad.policies.peract2.configuration import PerAct2Config
from biroad.policies.peract2.modeling import PerAct2

__all__ = ["PerAct2", "PerAct2Config"]
