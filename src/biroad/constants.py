"""Names every layer shares: role configurations, arms, cameras, observation keys, the keypose layout.

Imports nothing heavy (no torch, no MuJoCo), so a policy can name cameras and keys without importing the
simulator, and the simulator without importing torch.
"""

from __future__ import annotations

from biroad.roles import ARMS, BASE, REVERSED, ROLE_CONFIGS, check_role_config

__all__ = [
    "ARMS",
    "BASE",
    "CAMERAS",
    "DEFAULT_CAMERAS",
    "DEFAULT_IMAGE_SIZE",
    "DEFAULT_MAX_STEPS",
    "DEFAULT_NHIST",
    "KEYPOSE_DIM",
    "OBS_KEYS",
    "REVERSED",
    "ROLE_CONFIGS",
    "check_role_config",
]

# Cameras, with PerAct2's names.
FRONT = "front"
OVERHEAD = "overhead"
OVER_SHOULDER_LEFT = "over_shoulder_left"
OVER_SHOULDER_RIGHT = "over_shoulder_right"
WRIST_LEFT = "wrist_left"
WRIST_RIGHT = "wrist_right"
CAMERAS: tuple[str, ...] = (FRONT, OVERHEAD, OVER_SHOULDER_LEFT, OVER_SHOULDER_RIGHT, WRIST_LEFT, WRIST_RIGHT)
DEFAULT_CAMERAS: tuple[str, ...] = (FRONT, WRIST_LEFT, WRIST_RIGHT)  # the 3DFA PerAct2 setting
DEFAULT_IMAGE_SIZE = 128  # pixels per side (PerAct2 / 3DFA)
DEFAULT_NHIST = 3  # keyposes of proprioception history per observation (3DFA)
DEFAULT_MAX_STEPS = 25  # keypose steps per episode (the paper's evaluation)

# Observation keys.
RGB = "rgb"
DEPTH = "depth"
PCD = "pcd"
INTRINSICS = "intrinsics"
EXTRINSICS = "extrinsics"
PROPRIO = "proprio"
STATE = "state"
OBS_KEYS: tuple[str, ...] = (RGB, DEPTH, PCD, INTRINSICS, EXTRINSICS, PROPRIO, STATE)

# Keypose layout per arm: [x, y, z, qx, qy, qz, qw, gripper_open].
KEYPOSE_DIM = 8
