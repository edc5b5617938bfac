"""Training: the trainer, checkpoints, distributed set-up."""

from biroad.policies.checkpoint import CheckpointError, load_policy, resolve_checkpoint
from biroad.train.trainer import (
    SPEED_FIELDS,
    RunLockedError,
    TrainConfig,
    Trainer,
    check_unlocked,
    method_label,
    train,
)

__all__ = [
    "SPEED_FIELDS",
    "CheckpointError",
    "RunLockedError",
    "TrainConfig",
    "Trainer",
    "check_unlocked",
    "load_policy",
    "method_label",
    "resolve_checkpoint",
    "train",
]
