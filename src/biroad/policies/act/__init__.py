"""ACT (Action Chunking with Transformers), the paper's baseline, predicting chunks of keyposes."""

from biroad.policies.act.configuration import ACTConfig
from biroad.policies.act.modeling import ACT

__all__ = ["ACT", "ACTConfig"]
