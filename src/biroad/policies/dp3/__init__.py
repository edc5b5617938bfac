"""DP3 (3D Diffusion Policy), the paper's baseline, denoising chunks of keyposes from a point cloud."""

from biroad.policies.dp3.configuration import DP3Config
from biroad.policies.dp3.modeling import DP3

__all__ = ["DP3", "DP3Config"]
