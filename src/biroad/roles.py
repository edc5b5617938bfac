"""Names shared by every part of the project (no heavy imports here)."""

from __future__ import annotations

# The two role configurations of every task family. In "base" the left arm takes the task's role 0;
# in "reversed" the right arm does.
BASE = "base"
REVERSED = "reversed"
ROLE_CONFIGS: tuple[str, ...] = (BASE, REVERSED)

# Arm order on every paired axis: index 0 = left, 1 = right (as seen from behind the robots).
ARMS: tuple[str, ...] = ("left", "right")


def check_role_config(role_config: str) -> str:
    """Return ``role_config`` if it is known, else raise a ``ValueError`` naming the known ones."""
    if role_config not in ROLE_CONFIGS:
        raise ValueError(f"unknown role configuration {role_config!r}; expected one of {', '.join(ROLE_CONFIGS)}")
    return role_config
