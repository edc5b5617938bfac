"""The task families. Importing this package registers them."""

from biroad.sim.tasks import drawer, fridge, handover, laptop, oven, plate, shoes, sweep  # noqa: F401
from biroad.sim.tasks.base import SceneView, Task, get_task, list_tasks, register_task

__all__ = ["SceneView", "Task", "get_task", "list_tasks", "register_task"]
