"""Names and numbers of the workcell, defined once (the names every layer shares come from ``biroad.constants``)."""

from __future__ import annotations

from biroad.constants import (  # the shared names, re-exported for the suite's modules
    ARMS,
    BASE,
    CAMERAS,
    DEFAULT_CAMERAS,
    DEFAULT_IMAGE_SIZE,
    DEFAULT_MAX_STEPS,
    DEFAULT_NHIST,
    DEPTH,
    EXTRINSICS,
    FRONT,
    INTRINSICS,
    KEYPOSE_DIM,
    OBS_KEYS,
    OVER_SHOULDER_LEFT,
    OVER_SHOULDER_RIGHT,
    OVERHEAD,
    PCD,
    PROPRIO,
    REVERSED,
    RGB,
    ROLE_CONFIGS,
    STATE,
    WRIST_LEFT,
    WRIST_RIGHT,
)

__all__ = [
    "ARMS",
    "ARM_BASE_X",
    "ARM_BASE_Y",
    "BASE",
    "CAMERAS",
    "DEFAULT_CAMERAS",
    "DEFAULT_IMAGE_SIZE",
    "DEFAULT_MAX_STEPS",
    "DEFAULT_NHIST",
    "DEPTH",
    "EXTRINSICS",
    "FAILURE_REASONS",
    "FRONT",
    "INTRINSICS",
    "KEYPOSE_DIM",
    "OBS_KEYS",
    "OVERHEAD",
    "OVER_SHOULDER_LEFT",
    "OVER_SHOULDER_RIGHT",
    "PCD",
    "PROPRIO",
    "REVERSED",
    "RGB",
    "ROLE_CONFIGS",
    "STATE",
    "TABLE_TOP_Z",
    "TABLE_X",
    "TABLE_Y",
    "TIMEOUT",
    "UNREACHABLE",
    "UNSTABLE",
    "WRIST_LEFT",
    "WRIST_RIGHT",
]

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
