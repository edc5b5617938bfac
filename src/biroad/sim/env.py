"""The bimanual environment: one task family in one role configuration, as a ``gymnasium.Env``.

``make(task, role_config=...)`` builds the workcell with the task's objects; ``reset(seed=s)`` draws
the scene of episode ``(task, role_config, s)``; ``step(action)`` executes one keypose ``(2, 8)``.
Observations (``ncam`` cameras of ``H x W``)::

    rgb         (ncam, 3, H, W) uint8
    depth       (ncam, H, W)    float32, metres (z-depth)
    pcd         (ncam, 3, H, W) float32, world frame
    intrinsics  (ncam, 3, 3)    float32
    extrinsics  (ncam, 4, 4)    float32, camera-to-world (OpenCV axes)
    proprio     (2, 8)          float32, per arm TCP xyz, quaternion xyzw, gripper open (1) / closed (0)
    state       (S,)            float32, privileged object state (``env.state_names``), for debugging
                                and state-based policies

``info`` holds ``success``, ``failure_reason`` (None, "timeout", "unreachable", "unstable"),
``roles`` (the role name of the left and the right arm, for analysis only: never a policy input),
``instruction``, ``seed`` and ``step``.

``render_mode="rgb_array"``: ``render()`` returns a ``(render_size, render_size, 3)`` uint8 picture from
``render_camera`` (gymnasium's convention; the observations' cameras are unaffected). Every task and
configuration is registered with gymnasium as ``biroad/<Task>-<config>-v0`` (``biroad.sim.registration``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from biroad.roles import check_role_config
from biroad.sim import constants as C
from biroad.sim.executor import KeyposeExecutor
from biroad.sim.geometry import mat_to_quat
from biroad.sim.grasp import GraspManager, add_grasp_welds
from biroad.sim.render import Renderer, camera_extrinsics, depth_to_points
from biroad.sim.tasks.base import SceneView, Task, get_task, task_seed_key
from biroad.sim.workcell import MAX_IMAGE, Workcell, build_workcell

__all__ = ["BimanualEnv", "BimanualSim", "episode_rng", "make"]

SETTLE_AFTER_RESET = 0.3  # s of physics after placing the objects, so they rest on the table
_CONFIG_SALT = {C.BASE: 0, C.REVERSED: 1}


def episode_rng(task: str, role_config: str, seed: int) -> np.random.Generator:
    """The random stream of episode ``(task, role_config, seed)``.

    Streams of the two configurations are independent for the same seed; the scene distributions
    are mirror images of each other because the task draws base-frame scenes that the view mirrors.
    """
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"an episode seed is a non-negative int, got {seed!r}")
    return np.random.default_rng(np.random.SeedSequence([int(seed), task_seed_key(task), _CONFIG_SALT[role_config]]))


class BimanualSim:
    """Physics, grasping and keypose execution of one task in one configuration (no rendering)."""

    def __init__(self, task: str, role_config: str = C.BASE) -> None:
        check_role_config(role_config)
        self.task_name = task
        self.role_config = role_config
        self.task: Task = get_task(task)()
        spec = build_workcell()
        self.task.build(spec, mirrored=role_config == C.REVERSED)
        add_grasp_welds(spec, list(self.task.graspables))
        self.model = spec.compile()
        self.cell = Workcell(self.model)
        self.grasp = GraspManager(self.cell, list(self.task.graspables))
        self.executor = KeyposeExecutor(self.cell, self.grasp)
        self.view = SceneView(self, role_config)
        self.scene: dict[str, Any] = {}
        names: list[str] = []
        for b in self.task.state_bodies:
            names += [f"{b}.{k}" for k in ("x", "y", "z", "qx", "qy", "qz", "qw")]
        names += [f"{j}.q" for j in self.task.state_joints]
        names += ["left.holding", "right.holding"]
        self.state_names = tuple(names)

    @property
    def roles(self) -> tuple[str, str]:
        """Role names of (left arm, right arm)."""
        r0, r1 = self.task.roles
        return (r1, r0) if self.role_config == C.REVERSED else (r0, r1)

    def reset(self, seed: int) -> dict[str, Any]:
        """Put the scene of episode ``seed`` in place; returns the task's scene parameters."""
        rng = episode_rng(self.task_name, self.role_config, seed)
        m, d = self.model, self.cell.data
        mujoco.mj_resetData(m, d)
        self.cell.reset_robots()
        self.grasp.reset()
        self.executor.reset()
        self.scene = self.task.sample(rng)
        self.task.place(self.view, self.scene)
        mujoco.mj_forward(m, d)
        for _ in range(int(SETTLE_AFTER_RESET / m.opt.timestep)):
            mujoco.mj_step(m, d)
        d.time = 0.0
        return self.scene

    def state(self) -> np.ndarray:
        m, d = self.model, self.cell.data
        parts = []
        for b in self.task.state_bodies:
            bid = m.body(b).id
            parts += [d.xpos[bid], mat_to_quat(d.xmat[bid].reshape(3, 3))]
        parts.append(np.array([d.qpos[m.joint(j).qposadr[0]] for j in self.task.state_joints]))
        parts.append(np.array([float(h is not None) for h in self.grasp.holding]))
        return np.concatenate(parts).astype(np.float32)

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings raised so far (name -> count), empty when there were none."""
        return {mujoco.mjtWarning(i).name: int(w.number) for i, w in enumerate(self.cell.data.warning) if w.number}


class BimanualEnv(gym.Env):
    """A role-configurable bimanual task as a gymnasium environment; see the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}  # noqa: RUF012 (gymnasium's convention; ~2 keyposes/s)

    def __init__(
        self,
        task: str,
        *,
        role_config: str = C.BASE,
        cameras: Sequence[str] = C.DEFAULT_CAMERAS,
        image_size: int = C.DEFAULT_IMAGE_SIZE,
        max_steps: int = C.DEFAULT_MAX_STEPS,
        point_cloud: bool = True,
        render_mode: str | None = None,
        render_camera: str = C.FRONT,
        render_size: int = 256,
    ) -> None:
        cameras = tuple(cameras)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if render_camera not in C.CAMERAS:
            raise ValueError(f"unknown render_camera {render_camera!r}; known cameras: {', '.join(C.CAMERAS)}")
        if not isinstance(render_size, int) or not 16 <= render_size <= MAX_IMAGE:
            raise ValueError(f"render_size must be an int in [16, {MAX_IMAGE}], got {render_size!r}")
        unknown = [c for c in cameras if c not in C.CAMERAS]
        if unknown:
            raise ValueError(f"unknown camera(s) {unknown}; known cameras: {', '.join(C.CAMERAS)}")
        if len(set(cameras)) != len(cameras):
            raise ValueError(f"cameras must not repeat, got {cameras}")
        if not isinstance(image_size, int) or not 16 <= image_size <= MAX_IMAGE:
            raise ValueError(f"image_size must be an int in [16, {MAX_IMAGE}], got {image_size!r}")
        if not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive int, got {max_steps!r}")
        self.sim = BimanualSim(task, role_config)
        self.task_name = task
        self.role_config = role_config
        self.cameras = cameras
        self.image_size = image_size
        self.max_steps = max_steps
        self.point_cloud = point_cloud
        self.render_mode, self.render_camera, self.render_size = render_mode, render_camera, render_size
        self.instruction = self.sim.task.instruction
        self._renderer: Renderer | None = None
        self._picture_renderer: Renderer | None = None
        self._steps = 0
        self._seed: int | None = None
        n, h = len(cameras), image_size
        f32 = np.float32
        spaces = {
            C.RGB: gym.spaces.Box(0, 255, (n, 3, h, h), np.uint8),
            C.DEPTH: gym.spaces.Box(0.0, np.inf, (n, h, h), f32),
            C.PCD: gym.spaces.Box(-np.inf, np.inf, (n, 3, h, h), f32),
            C.INTRINSICS: gym.spaces.Box(-np.inf, np.inf, (n, 3, 3), f32),
            C.EXTRINSICS: gym.spaces.Box(-np.inf, np.inf, (n, 4, 4), f32),
            C.PROPRIO: gym.spaces.Box(-np.inf, np.inf, (2, C.KEYPOSE_DIM), f32),
            C.STATE: gym.spaces.Box(-np.inf, np.inf, (len(self.sim.state_names),), f32),
        }
        if not point_cloud:
            del spaces[C.PCD]
        self.observation_space = gym.spaces.Dict(spaces)
        low = np.tile(np.array([-2.0, -2.0, 0.0, -1, -1, -1, -1, 0.0]), (2, 1))
        high = np.tile(np.array([3.0, 2.0, 3.0, 1, 1, 1, 1, 1.0]), (2, 1))
        self.action_space = gym.spaces.Box(low, high, (2, C.KEYPOSE_DIM), np.float64)

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.sim.state_names

    @property
    def roles(self) -> tuple[str, str]:
        return self.sim.roles

    # -- gymnasium API ----------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start episode ``seed`` (drawn from the env's generator when None)."""
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2**31 - 1))
        self._seed = int(seed)
        self.sim.reset(self._seed)
        self._steps = 0
        return self._observe(), self._info(success=False, failure=None, detail="")

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._seed is None:
            raise RuntimeError("call reset() before step()")
        if self._steps >= self.max_steps:
            raise RuntimeError(f"the episode ended after {self.max_steps} steps; call reset() to start another")
        result = self.sim.executor.execute(action)
        self._steps += 1
        success = result.failure is None and bool(self.sim.task.success(self.sim.view))
        terminated = success or result.failure is not None
        truncated = not terminated and self._steps >= self.max_steps
        failure = result.failure or (C.TIMEOUT if truncated else None)
        info = self._info(success=success, failure=failure, detail=result.detail)
        return self._observe(), float(success), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The scene from ``render_camera``, ``(render_size, render_size, 3)`` uint8 (``render_mode="rgb_array"``;
        None without a render mode, as gymnasium's)."""
        if self.render_mode is None:
            return None
        if self._picture_renderer is None:
            self._picture_renderer = Renderer(self.sim.model, self.render_size, self.render_size)
        rgb, _ = self._picture_renderer.render(self.sim.cell.data, self.sim.cell.camera_ids[self.render_camera])
        return np.ascontiguousarray(rgb.transpose(1, 2, 0))

    def close(self) -> None:
        for r in (self._renderer, self._picture_renderer):
            if r is not None:
                r.close()
        self._renderer = self._picture_renderer = None

    # -- helpers ----------------------------------------------------------------------------------

    def _info(self, *, success: bool, failure: str | None, detail: str) -> dict[str, Any]:
        return {
            "success": success,
            "failure_reason": failure,
            "failure_detail": detail,
            "roles": self.sim.roles,
            "instruction": self.instruction,
            "seed": self._seed,
            "step": self._steps,
        }

    def _observe(self) -> dict[str, np.ndarray]:
        d = self.sim.cell.data
        n, h = len(self.cameras), self.image_size
        rgb = np.zeros((n, 3, h, h), np.uint8)
        depth = np.zeros((n, h, h), np.float32)
        pcd = np.zeros((n, 3, h, h), np.float32)
        intr = np.zeros((n, 3, 3), np.float32)
        extr = np.zeros((n, 4, 4), np.float32)
        if n:
            if self._renderer is None:
                self._renderer = Renderer(self.sim.model, h, h)
            for i, cam in enumerate(self.cameras):
                cid = self.sim.cell.camera_ids[cam]
                rgb[i], depth[i] = self._renderer.render(d, cid)
                k = self._renderer.intrinsics(cid)
                e = camera_extrinsics(d, cid)
                if self.point_cloud:
                    pcd[i] = depth_to_points(depth[i], k, e)
                intr[i], extr[i] = k, e
        obs = {
            C.RGB: rgb,
            C.DEPTH: depth,
            C.PCD: pcd,
            C.INTRINSICS: intr,
            C.EXTRINSICS: extr,
            C.PROPRIO: self.sim.cell.proprio(self.sim.executor.gripper_open).astype(np.float32),
            C.STATE: self.sim.state(),
        }
        if not self.point_cloud:
            del obs[C.PCD]
        return obs


def make(
    task: str,
    *,
    role_config: str = C.BASE,
    cameras: Sequence[str] = C.DEFAULT_CAMERAS,
    image_size: int = C.DEFAULT_IMAGE_SIZE,
    max_steps: int = C.DEFAULT_MAX_STEPS,
    point_cloud: bool = True,
    render_mode: str | None = None,
    render_camera: str = C.FRONT,
    render_size: int = 256,
) -> BimanualEnv:
    """Build the environment of ``task`` in ``role_config`` ("base" or "reversed").

    ``point_cloud=False`` leaves ``pcd`` out of the observations (it follows from ``depth``,
    ``intrinsics`` and ``extrinsics``), which saves its cost when recording datasets.
    ``gymnasium.make("biroad/<Task>-<config>-v0", ...)`` takes the same keywords.
    """
    return BimanualEnv(
        task,
        role_config=role_config,
        cameras=cameras,
        image_size=image_size,
        max_steps=max_steps,
        point_cloud=point_cloud,
        render_mode=render_mode,
        render_camera=render_camera,
        render_size=render_size,
    )
