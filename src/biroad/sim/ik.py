"""Inverse kinematics of one Panda with ``mink`` (differential IK as a QP, joint limits respected).

Each arm gets a small model of its own (the same kinematics at the same base pose, nothing else), so
the QP has 9 variables whatever the scene holds. Solves are warm-started from the previous solution:
along an interpolated Cartesian path, one or two iterations per waypoint suffice.
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from biroad.sim.panda import HOME_QPOS, add_panda

POS_TOL = 0.004  # m: a target counts as reached within 4 mm ...
ROT_TOL = 0.035  # rad: ... and 2 degrees
N_RESTARTS = 12  # fixed restart postures tried when the warm start gets stuck


@dataclass
class IKResult:
    qpos: np.ndarray  # (7,) arm joints
    pos_error: float  # m
    rot_error: float  # rad
    iterations: int

    @property
    def converged(self) -> bool:
        return self.pos_error <= POS_TOL and self.rot_error <= ROT_TOL


class ArmIK:
    """IK for the TCP of one arm whose base stands at ``base_pos`` with ``base_yaw``."""

    def __init__(self, base_pos: tuple[float, float, float], base_yaw: float = 0.0) -> None:
        spec = mujoco.MjSpec()
        spec.compiler.degree = False
        names = add_panda(spec, "", pos=base_pos, yaw=base_yaw, contype=0, conaffinity=0)
        self.model = spec.compile()
        self.configuration = mink.Configuration(self.model)
        self._tcp = names.tcp
        self.task = mink.FrameTask(self._tcp, "site", position_cost=1.0, orientation_cost=0.3, lm_damping=1e-3)
        self.posture = mink.PostureTask(self.model, cost=1e-3)
        q_home = np.zeros(self.model.nq)
        q_home[:7] = HOME_QPOS
        self.posture.set_target(q_home)
        self.limits = [mink.ConfigurationLimit(self.model, gain=0.95)]
        self._q = q_home.copy()
        # restart postures: home first, then a fixed draw inside the joint limits (deterministic)
        lo, hi = self.model.jnt_range[:7, 0], self.model.jnt_range[:7, 1]
        draws = np.random.default_rng(20261214).uniform(0.15, 0.85, size=(N_RESTARTS - 1, 7))
        self.restarts = np.vstack([HOME_QPOS, lo + draws * (hi - lo)])

    def fk(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP position (3,) and rotation matrix (3, 3) for arm joints ``q_arm`` (7,)."""
        q = self._q.copy()
        q[:7] = q_arm
        self.configuration.update(q)
        pose = self.configuration.get_transform_frame_to_world(self._tcp, "site")
        return pose.translation().copy(), pose.rotation().as_matrix().copy()

    def solve(
        self,
        pos: np.ndarray,
        rot: np.ndarray,
        q_init: np.ndarray,
        *,
        max_iters: int = 60,
        dt: float = 0.5,
    ) -> IKResult:
        """Joints that put the TCP at ``pos`` (3,) with rotation ``rot`` (3, 3), from ``q_init`` (7,)."""
        q = self._q.copy()
        q[:7] = np.clip(q_init, self.model.jnt_range[:7, 0], self.model.jnt_range[:7, 1])
        self.configuration.update(q)
        target = mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(np.asarray(rot)), np.asarray(pos))
        self.task.set_target(target)
        iterations = 0
        while iterations < max_iters:
            err = self.task.compute_error(self.configuration)  # (6,): translation, rotation
            if np.linalg.norm(err[:3]) <= 0.25 * POS_TOL and np.linalg.norm(err[3:]) <= 0.25 * ROT_TOL:
                break
            iterations += 1
            vel = mink.solve_ik(
                self.configuration,
                [self.task, self.posture],
                dt,
                solver="daqp",
                damping=1e-3,
                limits=self.limits,
            )
            self.configuration.integrate_inplace(vel, dt)
        err = self.task.compute_error(self.configuration)
        pos_err, rot_err = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
        return IKResult(self.configuration.q[:7].copy(), pos_err, rot_err, iterations)

    def solve_global(self, pos: np.ndarray, rot: np.ndarray, q_init: np.ndarray, *, max_iters: int = 150) -> IKResult:
        """``solve`` from ``q_init``, then, if that gets stuck, from the fixed restart postures.

        Returns the first converged solution (or the best failure), so the result is deterministic.
        """
        best = self.solve(pos, rot, q_init, max_iters=max_iters)
        if best.converged:
            return best
        for q0 in self.restarts:
            res = self.solve(pos, rot, q0, max_iters=max_iters)
            if res.converged:
                return res
            if res.pos_error + 0.1 * res.rot_error < best.pos_error + 0.1 * best.rot_error:
                best = res
        return best
