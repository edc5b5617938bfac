"""Names and numbers of the workcell, defined once."""

from __future__ import annotations

from biroad.roles import ARMS, BASE, REVERSED, ROLE_CONFIGS

__all__ = [
    "ARMS",
    "ARM_BASE_Y",
    "BASE",
    "CAMERAS",
    "DEFAULT_CAMERAS",
    "OBS_KEYS",
    "REVERSED",
    "ROLE_CONFIGS",
    "TABLE_TOP_Z",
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
DEFAULT_IMAGE_SIZE = 128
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

# Failure reasons reported in ``info["failure_reason"]``.
TIMEOUT = "timeout"  # the step limit came before success
UNREACHABLE = "unreachable"  # inverse kinematics found no pose within tolerance
UNSTABLE = "unstable"  # the physics diverged
FAILURE_REASONS: tuple[str, ...] = (TIMEOUT, UNREACHABLE, UNSTABLE)

# Workcell geometry (metres, world frame: z up, robots face +x, +y is the left arm's side).
TABLE_TOP_Z = 0.75  # table surface height (as RLBench)
TABLE_X = (-0.20, 1.05)  # table extent along x
TABLE_Y = (-0.80, 0.80)
ARM_BASE_X = 0.0  # robot bases sit on the table top at x = 0 ...
ARM_BASE_Y = 0.35  # ... at y = +0.35 (left) and -0.35 (right)

# Keypose layout per arm: [x, y, z, qx, qy, qz, qw, gripper_open].
KEYPOSE_DIM = 8
