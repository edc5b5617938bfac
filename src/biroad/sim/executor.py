"""Executing a keypose: IK, bounded-speed Cartesian interpolation tracked by joint servos, settle, gripper.

A keypose action ``(2, 8)`` holds, per arm, ``[x, y, z, qx, qy, qz, qw, gripper_open]`` (world frame,
TCP between the fingertips). Both arms move at once:

1. IK (mink) for both target poses, warm-started from the current joint targets; a target that IK
   cannot reach within 4 mm / 2 degrees ends the step with failure ``unreachable`` (nothing moves).
2. A straight-line path in Cartesian space (position lerp, orientation slerp) with a smooth time law,
   its duration set by the slower arm's distance at bounded linear and angular speed; IK every 20 ms
   of the path gives joint targets, linearly interpolated per physics step for the joint servos.
3. Settle until the arms are still (or a time cap).
4. The gripper command, if it changed: closing drives the fingers until they stop, then attaches the
   graspable object both pads touch; opening releases it, then opens.

Physics trouble (non-finite state, MuJoCo's bad-acceleration reset, runaway velocities) ends the step
with failure ``unstable``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from biroad.sim import constants as C
from biroad.sim.geometry import mat_to_quat, quat_to_mat, rotation_angle, slerp
from biroad.sim.grasp import GraspManager
from biroad.sim.ik import ArmIK
from biroad.sim.panda import FINGER_TRAVEL, HOME_QPOS
from biroad.sim.workcell import Workcell

PATH_POS_TOL = 0.01  # m: a waypoint IK further off the straight line than this abandons the line ...
PATH_ROT_TOL = 0.09  # rad: ... or rotated by more than 5 degrees


@dataclass(frozen=True)
class ExecutorConfig:
    """Motion limits of keypose execution (all times in simulated seconds)."""

    linear_speed: float = 0.6  # m/s peak TCP speed (the Panda allows 1.7)
    angular_speed: float = 2.0  # rad/s peak TCP rotation speed
    min_duration: float = 0.12  # s, even for tiny moves
    waypoint_dt: float = 0.02  # s between IK waypoints along the path
    settle_max: float = 0.35  # s at most waiting for the arms to come to rest
    settle_speed: float = 0.03  # rad/s: joints slower than this count as at rest
    gripper_time: float = 0.35  # s for the fingers to close or open
    max_joint_speed: float = 20.0  # rad/s: faster means the physics has diverged


@dataclass
class StepResult:
    failure: str | None = None  # None, "unreachable" or "unstable"
    detail: str = ""
    sim_time: float = 0.0  # simulated seconds spent


def validate_action(action: np.ndarray) -> np.ndarray:
    """Check a keypose action and return it as a float64 ``(2, 8)`` array with unit quaternions."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (2, C.KEYPOSE_DIM):
        raise ValueError(
            f"a keypose action has shape (2, 8): per arm (left, right) [x, y, z, qx, qy, qz, qw, "
            f"gripper_open]; got shape {a.shape}"
        )
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(f"the keypose action holds a non-finite value at [{bad[0]}, {bad[1]}]: {a[tuple(bad)]}")
    norms = np.linalg.norm(a[:, 3:7], axis=1)
    if (norms < 1e-6).any():
        raise ValueError(f"the keypose quaternions (xyzw) must be non-zero; got norms {norms}")
    a = a.copy()
    a[:, 3:7] /= norms[:, None]
    a[:, 7] = np.clip(a[:, 7], 0.0, 1.0)
    return a


class KeyposeExecutor:
    """Moves the two arms of a ``Workcell`` to keyposes."""

    def __init__(self, cell: Workcell, grasp: GraspManager, config: ExecutorConfig | None = None) -> None:
        self.cell = cell
        self.grasp = grasp
        self.config = config or ExecutorConfig()
        m = cell.model
        self.ik = tuple(ArmIK(tuple(m.body_pos[m.body(f"{p}link0").id]), 0.0) for p in ("left/", "right/"))
        self._substeps = max(1, round(self.config.waypoint_dt / m.opt.timestep))
        self.q_cmd = np.stack([HOME_QPOS, HOME_QPOS])  # (2, 7) joint targets
        self.gripper_open = np.ones(2)  # commanded state: 1 open, 0 closed
        # called every ``waypoint_dt`` of simulated time while executing (e.g. to film a video)
        self.frame_callback: Callable[[], None] | None = None

    def reset(self) -> None:
        self.q_cmd = np.stack([HOME_QPOS, HOME_QPOS])
        self.gripper_open = np.ones(2)

    # -- physics ----------------------------------------------------------------------------------

    def _set_arm_ctrl(self, q: np.ndarray) -> None:
        d = self.cell.data
        for arm in (0, 1):
            d.ctrl[self.cell.arms[arm].act] = q[arm]

    def _step(self, n: int) -> str | None:
        m, d = self.cell.model, self.cell.data
        bad_before = d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number
        for _ in range(n):
            mujoco.mj_step(m, d)
            if self.frame_callback is not None and round(d.time / m.opt.timestep) % self._substeps == 0:
                self.frame_callback()
        if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number != bad_before:
            return "MuJoCo reset the simulation after a bad acceleration"
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return "non-finite physics state"
        dofs = np.concatenate([a.dof for a in self.cell.arms])
        if np.abs(d.qvel[dofs]).max() > self.config.max_joint_speed:
            return "runaway joint velocity"
        return None

    # -- one keypose ------------------------------------------------------------------------------

    def execute(self, action: np.ndarray) -> StepResult:
        a = validate_action(action)
        cfg = self.config
        dt = self.cell.model.opt.timestep
        start = self.cell.data.time
        targets = [(a[i, :3], quat_to_mat(a[i, 3:7])) for i in (0, 1)]
        starts = [self.ik[i].fk(self.q_cmd[i]) for i in (0, 1)]

        # 1. reachability of the final poses
        finals = []
        for i in (0, 1):
            res = self.ik[i].solve_global(*targets[i], self.q_cmd[i])
            if not res.converged:
                return StepResult(
                    C.UNREACHABLE,
                    f"{C.ARMS[i]} arm: no IK solution within tolerance (residual "
                    f"{1e3 * res.pos_error:.1f} mm, {np.degrees(res.rot_error):.1f} deg)",
                )
            finals.append(res.qpos)

        # 2. the path: a straight line in Cartesian space for both arms over the same duration
        # (smoothstep time law: peak speed 1.5x the mean), or, for an arm whose IK cannot follow that
        # line (a joint limit in the way), a joint-space move to the verified final solution
        duration = cfg.min_duration
        for (p0, r0), (p1, r1) in zip(starts, targets, strict=True):
            duration = max(
                duration,
                1.5 * np.linalg.norm(p1 - p0) / cfg.linear_speed,
                1.5 * rotation_angle(r0, r1) / cfg.angular_speed,
            )
        n_way = max(1, int(np.ceil(duration / cfg.waypoint_dt)))
        path_q = np.empty((n_way, 2, 7))
        for i in (0, 1):
            path_q[:, i] = self._cartesian_path(i, starts[i], targets[i], a[i, 3:7], n_way)
            if np.isnan(path_q[0, i]).any():  # NaN marks a line the IK could not follow
                for k in range(n_way):
                    t = (k + 1) / n_way
                    s = t * t * (3.0 - 2.0 * t)
                    path_q[k, i] = self.q_cmd[i] + s * (finals[i] - self.q_cmd[i])
        q_from = self.q_cmd.copy()
        for k in range(n_way):
            q_to = path_q[k]
            for j in range(self._substeps):
                self._set_arm_ctrl(q_from + (j + 1) / self._substeps * (q_to - q_from))
                err = self._step(1)
                if err:
                    return StepResult(C.UNSTABLE, err, self.cell.data.time - start)
            q_from = q_to
        self.q_cmd = path_q[-1].copy()

        # 3. settle
        dofs = np.concatenate([arm.dof for arm in self.cell.arms])
        for _ in range(int(cfg.settle_max / (self._substeps * dt))):
            if np.abs(self.cell.data.qvel[dofs]).max() < cfg.settle_speed:
                break
            err = self._step(self._substeps)
            if err:
                return StepResult(C.UNSTABLE, err, self.cell.data.time - start)

        # 4. grippers
        want_open = a[:, 7] > 0.5
        changed = [i for i in (0, 1) if want_open[i] != (self.gripper_open[i] > 0.5)]
        if changed:
            for i in changed:
                if want_open[i]:
                    self.grasp.release(i)
                self.cell.data.ctrl[self.cell.arms[i].gripper_act] = FINGER_TRAVEL if want_open[i] else 0.0
                self.gripper_open[i] = 1.0 if want_open[i] else 0.0
            err = self._run_gripper(changed)
            if err:
                return StepResult(C.UNSTABLE, err, self.cell.data.time - start)
            for i in changed:
                if not want_open[i] and self.grasp.holding[i] is None:
                    body = self.grasp.closed_on(i)
                    if body is not None:
                        self.grasp.attach(i, body)
            # let a released object drop, an attached one settle in the hand
            err = self._step(int(0.1 / dt))
            if err:
                return StepResult(C.UNSTABLE, err, self.cell.data.time - start)
        return StepResult(None, "", self.cell.data.time - start)

    def _cartesian_path(self, arm: int, start, target, quat1: np.ndarray, n_way: int) -> np.ndarray:
        """Joint targets ``(n_way, 7)`` along the straight line; all NaN if IK loses the line."""
        (p0, r0), (p1, _) = start, target
        quat0 = mat_to_quat(r0)
        out = np.empty((n_way, 7))
        q = self.q_cmd[arm].copy()
        for k in range(1, n_way + 1):
            t = k / n_way
            s = t * t * (3.0 - 2.0 * t)
            res = self.ik[arm].solve(
                p0 + s * (p1 - p0), quat_to_mat(slerp(quat0, quat1, s)), q, max_iters=8 if k < n_way else 150
            )
            if res.pos_error > PATH_POS_TOL or res.rot_error > PATH_ROT_TOL or (k == n_way and not res.converged):
                out[:] = np.nan
                return out
            q = res.qpos
            out[k - 1] = q
        return out

    def _run_gripper(self, arms: list[int]) -> str | None:
        """Drive the fingers until they stop moving (or the gripper time is up)."""
        cfg, d = self.config, self.cell.data
        dt = self.cell.model.opt.timestep
        finger_dofs = np.concatenate([self.cell.arms[i].finger_dof for i in arms])
        steps = int(cfg.gripper_time / (self._substeps * dt))
        for k in range(steps):
            err = self._step(self._substeps)
            if err:
                return err
            if k >= 3 and np.abs(d.qvel[finger_dofs]).max() < 1e-3:
                break
        return None
