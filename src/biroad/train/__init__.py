"""Training: the trainer, checkpoints, distributed set-up."""

from biroad.train.checkpoint import CheckpointError, load_policy, resolve_checkpoint
from biroad.train.trainer import TrainConfig, method_label, offline_metrics, train

__all__ = [
    "CheckpointError",
    "TrainConfig",
    "load_policy",
    "method_label",
    "offline_metrics",
    "resolve_checkpoint",
    "train",
]
