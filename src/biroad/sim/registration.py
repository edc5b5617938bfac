"""The suite's gymnasium ids: every task family in both role configurations.

``biroad/<Task>-<config>-v0``, the task's name in CamelCase (``put_item_in_drawer`` -> ``PutItemInDrawer``) and
the configuration (``base`` or ``reversed``)::

    import gymnasium, biroad.sim
    env = gymnasium.make("biroad/PutItemInDrawer-reversed-v0", render_mode="rgb_array")
    # or without the import: gymnasium.make("biroad.sim:biroad/PutItemInDrawer-reversed-v0")

Importing ``biroad.sim`` registers them; ``gymnasium.make`` takes ``biroad.sim.make``'s keywords (cameras,
image_size, max_steps, point_cloud, render_mode, render_camera, render_size). The env ends its own episodes
(``max_steps`` keyposes: ``truncated``), so no time-limit wrapper is added.
"""

from __future__ import annotations

import gymnasium as gym

from biroad.constants import ROLE_CONFIGS, check_role_config
from biroad.sim.tasks import list_tasks

__all__ = ["NAMESPACE", "env_id", "env_ids", "register_envs"]

NAMESPACE = "biroad"


def env_id(task: str, role_config: str) -> str:
    """The gymnasium id of ``task`` in ``role_config``: ``biroad/<Task>-<config>-v0``."""
    check_role_config(role_config)
    return f"{NAMESPACE}/{''.join(w.capitalize() for w in task.split('_'))}-{role_config}-v0"


def env_ids() -> list[str]:
    """Every registered id, task by task, base before reversed."""
    return [env_id(t, rc) for t in list_tasks() for rc in ROLE_CONFIGS]


def register_envs() -> list[str]:
    """Register every task and configuration with gymnasium (again: nothing happens); returns the ids."""
    for task in list_tasks():
        for rc in ROLE_CONFIGS:
            name = env_id(task, rc)
            if name not in gym.registry:
                gym.register(
                    id=name, entry_point="biroad.sim.env:BimanualEnv", kwargs={"task": task, "role_config": rc}
                )
    return env_ids()
