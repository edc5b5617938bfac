"""The task contract, the registry, and the mirrored view that makes role reversal exact.

A task is written once, for the **base** configuration, in which the left arm takes role 0. It
never touches world coordinates directly: it reads and writes the scene through a ``SceneView``. In
the ``reversed`` configuration the view reflects every pose about y = 0 and swaps the arms, so the
reversed episode is the mirror image of a base episode (up to randomisation, and up to the Panda's
own chirality, which the inverse kinematics absorbs).

Hooks (dm_control / robosuite style, all in the base frame):

* ``build(spec, mirrored)`` adds the task's bodies to the workcell spec. ``mirrored`` is True for the
  reversed configuration; only chiral objects (a hinge on one side) need to use it.
* ``sample(rng)`` draws the scene parameters from the ranges written in the task class.
* ``place(view, scene)`` puts the objects where ``scene`` says.
* ``success(view)`` checks the goal.
* ``expert(view, scene)`` yields the scripted expert's keyposes ``(2, 8)``, row = role, one at a
  time, reading the current state through the view between keyposes.
"""

from __future__ import annotations

import difflib
import zlib
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from typing import Any, ClassVar

import mujoco
import numpy as np

from biroad.sim import constants as C
from biroad.sim.geometry import (
    mat_to_quat,
    mirror_pos,
    mirror_quat,
    mirror_rot,
    xyzw_to_wxyz,
)

__all__ = ["SceneView", "Task", "get_task", "list_tasks", "register_task"]

_REGISTRY: dict[str, type[Task]] = {}


def register_task(name: str) -> Callable[[type[Task]], type[Task]]:
    """Class decorator: register a task under ``name`` (a duplicate name is refused)."""

    def deco(cls: type[Task]) -> type[Task]:
        if name in _REGISTRY:
            raise ValueError(f"a task named {name!r} is registered already ({_REGISTRY[name].__qualname__})")
        for attr in ("instruction", "roles"):
            if not getattr(cls, attr, None):
                raise TypeError(f"task {name!r} must define the class attribute {attr!r}")
        if len(cls.roles) != 2:
            raise TypeError(f"task {name!r} must name exactly two roles, got {cls.roles!r}")
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return deco


def list_tasks() -> list[str]:
    """Names of the registered tasks, sorted."""
    _load_builtin_tasks()
    return sorted(_REGISTRY)


def get_task(name: str) -> type[Task]:
    """The task class registered as ``name``; an unknown name is answered with the known ones."""
    _load_builtin_tasks()
    if name not in _REGISTRY:
        close = difflib.get_close_matches(name, list(_REGISTRY), n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise KeyError(f"unknown task {name!r}; known tasks: {', '.join(sorted(_REGISTRY))}.{hint}")
    return _REGISTRY[name]


def _load_builtin_tasks() -> None:
    from biroad.sim import tasks  # noqa: F401  (importing the package registers its tasks)


def task_seed_key(name: str) -> int:
    """A stable integer per task name, mixed into episode seeds."""
    return zlib.crc32(name.encode())


class Task(ABC):
    """A bimanual task family; see the module docstring for the hooks."""

    name: ClassVar[str] = ""
    instruction: ClassVar[str] = ""  # one instruction shared by both configurations
    roles: ClassVar[tuple[str, str]] = ("", "")  # role 0 (left arm in base), role 1
    graspables: ClassVar[tuple[str, ...]] = ()  # bodies a gripper can attach
    state_bodies: ClassVar[tuple[str, ...]] = ()  # bodies whose poses form the privileged state
    state_joints: ClassVar[tuple[str, ...]] = ()  # object joints whose positions join the state
    # Raise it when a change to the task makes its expert give other episodes: a demonstration store records
    # the versions it was collected with and refuses to grow with others.
    expert_version: ClassVar[int] = 1

    @abstractmethod
    def build(self, spec: mujoco.MjSpec, *, mirrored: bool) -> None: ...

    @abstractmethod
    def sample(self, rng: np.random.Generator) -> dict[str, Any]: ...

    @abstractmethod
    def place(self, view: SceneView, scene: dict[str, Any]) -> None: ...

    @abstractmethod
    def success(self, view: SceneView) -> bool: ...

    @abstractmethod
    def expert(self, view: SceneView, scene: dict[str, Any]) -> Iterator[np.ndarray]: ...


class SceneView:
    """The scene as the task sees it: the base frame, arms indexed by role.

    In the base configuration this is the world itself and role ``r`` is arm ``r``; in the reversed
    configuration poses are reflected about y = 0 and role ``r`` is arm ``1 - r``.
    """

    def __init__(self, sim: Any, role_config: str) -> None:
        self.sim = sim  # biroad.sim.env.BimanualSim
        self.reversed = role_config == C.REVERSED
        self.model: mujoco.MjModel = sim.cell.model
        self.data: mujoco.MjData = sim.cell.data

    # -- frames -----------------------------------------------------------------------------------

    def arm(self, role: int) -> int:
        """The arm index (0 left, 1 right) that plays ``role``."""
        return 1 - role if self.reversed else role

    def _pos(self, p: np.ndarray) -> np.ndarray:
        return mirror_pos(p) if self.reversed else np.array(p, dtype=np.float64)

    def _quat(self, q_xyzw: np.ndarray) -> np.ndarray:
        return mirror_quat(q_xyzw) if self.reversed else np.array(q_xyzw, dtype=np.float64)

    def _mat(self, m: np.ndarray) -> np.ndarray:
        return mirror_rot(m) if self.reversed else np.array(m, dtype=np.float64)

    # -- reading ----------------------------------------------------------------------------------

    def body_pos(self, name: str) -> np.ndarray:
        return self._pos(self.data.xpos[self.model.body(name).id])

    def body_mat(self, name: str) -> np.ndarray:
        return self._mat(self.data.xmat[self.model.body(name).id].reshape(3, 3))

    def body_quat(self, name: str) -> np.ndarray:
        """xyzw."""
        return mat_to_quat(self.body_mat(name))

    def site_pos(self, name: str) -> np.ndarray:
        return self._pos(self.data.site_xpos[self.model.site(name).id])

    def geom_pos(self, name: str) -> np.ndarray:
        return self._pos(self.data.geom_xpos[self.model.geom(name).id])

    def joint_qpos(self, name: str) -> float:
        return float(self.data.qpos[self.model.joint(name).qposadr[0]])

    def tcp(self, role: int) -> tuple[np.ndarray, np.ndarray]:
        pos, mat = self.sim.cell.tcp_pose(self.arm(role))
        return self._pos(pos), self._mat(mat)

    def holding(self, role: int) -> str | None:
        body = self.sim.grasp.holding[self.arm(role)]
        return None if body is None else self.model.body(body).name

    def holders(self, body: str) -> list[int]:
        """Roles whose gripper holds ``body``."""
        bid = self.model.body(body).id
        return sorted(r for r in (0, 1) if self.sim.grasp.holding[self.arm(r)] == bid)

    def first_grasper(self, body: str) -> int | None:
        """The role that attached ``body`` first this episode."""
        arm = self.sim.grasp.first_grasper.get(self.model.body(body).id)
        return None if arm is None else (1 - arm if self.reversed else arm)

    def gripper_open(self, role: int) -> bool:
        return bool(self.sim.executor.gripper_open[self.arm(role)] > 0.5)

    # -- writing ----------------------------------------------------------------------------------

    def set_free_pose(self, body: str, pos: np.ndarray, quat_xyzw: np.ndarray) -> None:
        """Pose a body that has a free joint (base-frame pose)."""
        b = self.model.body(body)
        jnt = int(self.model.body_jntadr[b.id])
        if jnt < 0 or self.model.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(f"body {body!r} has no free joint; use set_mocap_pose for fixed objects")
        adr = int(self.model.jnt_qposadr[jnt])
        self.data.qpos[adr : adr + 3] = self._pos(pos)
        self.data.qpos[adr + 3 : adr + 7] = xyzw_to_wxyz(self._quat(quat_xyzw))
        self.data.qvel[int(self.model.jnt_dofadr[jnt]) : int(self.model.jnt_dofadr[jnt]) + 6] = 0.0

    def set_mocap_pose(self, body: str, pos: np.ndarray, quat_xyzw: np.ndarray) -> None:
        """Pose a fixed (mocap) body such as a cabinet (base-frame pose)."""
        mocap = int(self.model.body_mocapid[self.model.body(body).id])
        if mocap < 0:
            raise ValueError(f"body {body!r} is not a mocap body")
        self.data.mocap_pos[mocap] = self._pos(pos)
        self.data.mocap_quat[mocap] = xyzw_to_wxyz(self._quat(quat_xyzw))

    def set_joint_qpos(self, name: str, value: float) -> None:
        j = self.model.joint(name)
        self.data.qpos[j.qposadr[0]] = value
        self.data.qvel[j.dofadr[0]] = 0.0

    # -- keyposes ---------------------------------------------------------------------------------

    def to_action(self, by_role: np.ndarray) -> np.ndarray:
        """A base-frame keypose ``(2, 8)`` with rows by role -> the world action, rows by arm."""
        by_role = np.asarray(by_role, dtype=np.float64)
        action = np.empty_like(by_role)
        for role in (0, 1):
            row = by_role[role].copy()
            row[:3] = self._pos(row[:3])
            row[3:7] = self._quat(row[3:7])
            action[self.arm(role)] = row
        return action

    def rest_pose(self, role: int, gripper_open: bool | None = None) -> np.ndarray:
        """The current TCP pose of ``role`` as a keypose row (stay where you are)."""
        pos, mat = self.tcp(role)
        g = self.gripper_open(role) if gripper_open is None else gripper_open
        return keypose_row(pos, mat, g)


def keypose_row(pos: np.ndarray, rot: np.ndarray, gripper_open: bool | float) -> np.ndarray:
    """One arm's keypose ``(8,)`` from a position, a rotation matrix (or xyzw quaternion) and the gripper."""
    rot = np.asarray(rot, dtype=np.float64)
    q = mat_to_quat(rot) if rot.shape == (3, 3) else rot / np.linalg.norm(rot)
    return np.concatenate([np.asarray(pos, dtype=np.float64), q, [float(gripper_open)]])
