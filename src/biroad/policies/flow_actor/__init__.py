"""The 3D flow-matching actor (3DFA-style) with BiRoAD insertion points."""

from biroad.policies.flow_actor.configuration import (
    BIROAD_MODES,
    BIROAD_VARIANTS,
    PLACEMENTS,
    PRESETS,
    STAGES,
    TRAIN_DEFAULTS,
    FlowActorConfig,
)
from biroad.policies.flow_actor.modeling import FlowActor

__all__ = [
    "BIROAD_MODES",
    "BIROAD_VARIANTS",
    "PLACEMENTS",
    "PRESETS",
    "STAGES",
    "TRAIN_DEFAULTS",
    "FlowActor",
    "FlowActorConfig",
]
