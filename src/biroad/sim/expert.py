"""Running a task's scripted expert on one episode."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from biroad.sim import constants as C
from biroad.sim.env import BimanualEnv

__all__ = ["ExpertResult", "run_expert"]

_PERTURB_STREAM = 0x9E77  # the perturbations' random stream, apart from the scene's


@dataclass
class ExpertResult:
    """What the expert did in episode ``(task, role_config, seed)``.

    ``keyposes[k]`` is the world-frame action ``(2, 8)`` (rows: left, right arm) the expert chose at step
    ``k``; ``observations[k]`` is the observation it was chosen from, so ``(observations[k], keyposes[k])`` is
    one training transition; ``observations[-1]`` is the final observation (``K + 1`` in all, when
    cameras were given; empty otherwise). ``executed[k]`` is the action the arms were sent: the keypose
    itself, or with ``perturb`` a keypose with some arms' positions displaced (see ``run_expert``).
    """

    task: str
    role_config: str
    seed: int
    success: bool
    failure_reason: str | None
    keyposes: np.ndarray  # (K, 2, 8) float64
    roles: tuple[str, str]
    instruction: str
    observations: list[dict[str, np.ndarray]] = field(default_factory=list)
    detail: str = ""
    executed: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, C.KEYPOSE_DIM)))  # (K, 2, 8) float64

    @property
    def steps(self) -> int:
        return len(self.keyposes)


def run_expert(
    task: str,
    *,
    role_config: str,
    seed: int,
    cameras: Sequence[str] = (),
    image_size: int = C.DEFAULT_IMAGE_SIZE,
    env: BimanualEnv | None = None,
    perturb: float = 0.0,
    push_scale: float = 0.0,
) -> ExpertResult:
    """Run the scripted expert of ``task`` on episode ``(role_config, seed)``.

    Args:
        cameras: cameras to record at every keypose (none by default: fast).
        env: an environment of that task and configuration to reuse (its cameras and image size are
            used); one is built when None.
        perturb: recovery demonstrations (DART, Laskey et al. 2017), in metres. When > 0, an arm is sent to
            its keypose displaced by noise ``N(0, perturb^2)`` per axis, clipped at ``2 perturb``, if it neither
            grasps nor releases at this keypose and either holds nothing with an open gripper (a closed, empty one
            pushes: displacing it breaks a push) or holds a part that moves on a hinge or slide (a door, a lid,
            a drawer: the joint takes up the displacement); an arm holding a free object is never displaced (the
            object's placement is what the task checks). The keypose recorded (the label) stays the expert's, so
            the next observation shows the arm, and maybe a door, off the expert's path, and the keypose chosen
            from it leads back: what a policy whose own steps land a little off needs to have seen. The noise
            comes from the seed (deterministic).
        push_scale: displace closed, empty grippers that touch nothing (a pusher on its way to a push, or to
            the start of one) too, by this fraction of the same noise (e.g. 1/3: sigma ``perturb / 3``, clipped
            at ``2 perturb / 3``); a gripper already pushing or pressing on something stays on the expert's path.
            0 leaves every closed, empty gripper on it. Pushes are sensitive: at 1/3 the plate's expert fails 2
            of 24 seeds (at 1, 12 of 24).
    """
    if perturb < 0:
        raise ValueError(f"perturb is a distance in metres and must be >= 0, got {perturb}")
    if not 0 <= push_scale <= 1:
        raise ValueError(f"push_scale is a fraction of perturb and must be in [0, 1], got {push_scale}")
    own = env is None
    if env is None:
        env = BimanualEnv(task, role_config=role_config, cameras=cameras, image_size=image_size)
    elif env.task_name != task or env.role_config != role_config:
        raise ValueError(f"env is {env.task_name}/{env.role_config}, asked to run the expert of {task}/{role_config}")
    try:
        obs, info = env.reset(seed=seed)
        record = bool(env.cameras)
        observations: list[dict[str, Any]] = [obs] if record else []
        keyposes: list[np.ndarray] = []
        executed: list[np.ndarray] = []
        noise = np.random.default_rng([seed, _PERTURB_STREAM])
        was_open = np.ones(2, dtype=bool)  # the arms start with open grippers
        sim = env.sim
        success, failure, detail = False, None, ""
        expert = sim.task.expert(sim.view, sim.scene)
        for by_role in expert:
            if len(keyposes) >= env.max_steps:
                failure, detail = C.TIMEOUT, f"the expert needs more than {env.max_steps} keyposes"
                break
            action = sim.view.to_action(by_role)
            keyposes.append(action)
            sent = action
            is_open = action[:, C.KEYPOSE_DIM - 1] > 0.5
            if perturb > 0:
                steady = is_open == was_open  # not grasping, not releasing at this keypose
                holds_part = np.array([sim.grasp.holds_articulated(arm) for arm in (0, 1)])
                # a closed, empty gripper on its way (touching nothing): not yet pushing or pressing
                pusher = ~is_open & np.array(
                    [sim.grasp.holding[arm] is None and not sim.cell.touches_anything(arm) for arm in (0, 1)]
                )
                scale = np.where(is_open | holds_part, 1.0, np.where(pusher, push_scale, 0.0)) * steady
                shift = np.clip(noise.normal(0.0, perturb, size=(2, 3)), -2 * perturb, 2 * perturb)
                sent = action.copy()
                sent[:, :3] += shift * scale[:, None]
            was_open = is_open
            executed.append(sent)
            obs, _, terminated, truncated, info = env.step(sent)
            if record:
                observations.append(obs)
            success, failure, detail = info["success"], info["failure_reason"], info["failure_detail"]
            if terminated or truncated:
                break
        else:
            if not success and failure is None:
                failure, detail = "expert_incomplete", "the expert finished its keyposes without success"
        return ExpertResult(
            task=task,
            role_config=role_config,
            seed=seed,
            success=bool(success),
            failure_reason=None if success else failure,
            keyposes=np.array(keyposes, dtype=np.float64).reshape(-1, 2, C.KEYPOSE_DIM),
            roles=sim.roles,
            instruction=sim.task.instruction,
            observations=observations,
            detail=detail,
            executed=np.array(executed, dtype=np.float64).reshape(-1, 2, C.KEYPOSE_DIM),
        )
    finally:
        if own:
            env.close()
