"""The role-configurable bimanual suite in MuJoCo (no torch here).

Two Franka Panda arms side by side, task families in a base-role and a role-reversed configuration,
scripted experts, RGB-D cameras and point clouds::

    from biroad import sim
    env = sim.make("handover", role_config="reversed")
    obs, info = env.reset(seed=3)
    result = sim.run_expert("handover", role_config="base", seed=3)
    env = gymnasium.make("biroad/Handover-reversed-v0", render_mode="rgb_array")   # the same, through gymnasium
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering by default

from biroad.sim.constants import CAMERAS, DEFAULT_CAMERAS, ROLE_CONFIGS
from biroad.sim.env import BimanualEnv, make
from biroad.sim.expert import ExpertResult, run_expert
from biroad.sim.registration import env_id, env_ids, register_envs
from biroad.sim.tasks import get_task, list_tasks, register_task

register_envs()  # gymnasium.make("biroad/<Task>-<config>-v0")

__all__ = [
    "CAMERAS",
    "DEFAULT_CAMERAS",
    "ROLE_CONFIGS",
    "BimanualEnv",
    "ExpertResult",
    "env_id",
    "env_ids",
    "get_task",
    "list_tasks",
    "make",
    "register_envs",
    "register_task",
    "run_expert",
]
