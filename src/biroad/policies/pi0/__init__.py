"""The π0-style vision-language-action policy with BiRoAD on its suffix."""

from biroad.policies.pi0.configuration import BIROAD_VARIANTS, INFERENCE_FIELDS, PRESETS, TRAIN_DEFAULTS, Pi0Config
from biroad.policies.pi0.modeling import Pi0

__all__ = ["BIROAD_VARIANTS", "INFERENCE_FIELDS", "PRESETS", "TRAIN_DEFAULTS", "Pi0", "Pi0Config"]
