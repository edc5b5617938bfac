"""Where a policy leaves the expert's path: teacher-forced against closed-loop keypose errors.

Offline errors (``biroad keypose-errors``) score a policy on the expert's own observations; in an episode
the policy sees the states its own keyposes led to. ``closed_loop_drift`` runs both on the same evaluation
episode: for each step ``k`` it predicts from the expert's observation ``k`` (teacher-forced) and from the
closed loop's observation ``k``, and compares both with the expert's keypose ``k``; it also measures how
far the arms have drifted from where the expert had them. A policy that is right teacher-forced and
wrong in closed loop has not learnt to act from states a little off the expert's path (what recovery
demonstrations, ``biroad collect --perturb``, are for)::

    rows = closed_loop_drift(load_policy("runs/x"), "take_tray_out_of_oven", "base", episodes=5)
    print(drift_table(rows))

The closed loop uses the evaluation's seeds, noise and step limit, so it is the episode ``biroad eval``
rolls out. Steps are compared by index: once a closed loop repeats or skips a keypose, its later steps no
longer line up with the expert's. Each row therefore also names the expert step whose keypose the closed-loop
prediction is nearest to (``nearest_step``): where that is not the row's own step, the loop is behind or
ahead of the expert, and the distance to the nearest keypose says how far off it is in that phase.
"""

from __future__ import annotations

import warnings
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

__all__ = ["DriftStep", "closed_loop_drift", "drift_table"]


@dataclass(frozen=True)
class DriftStep:
    """Step ``step`` of one episode; distances are per arm (left, right), cm."""

    task: str
    role_config: str
    seed: int
    step: int
    teacher_forced_cm: tuple[float, float]  # prediction from the expert's observation vs the expert's keypose
    closed_loop_cm: tuple[float, float]  # prediction from the closed loop's observation vs the expert's keypose
    arm_drift_cm: tuple[float, float]  # the closed loop's arm positions vs the expert's, when predicting
    nearest_step: int = -1  # the expert's step whose keypose position the closed-loop prediction is nearest
    nearest_cm: float = float("nan")  # and the worse arm's distance to it

    DISTANCES = ("teacher_forced_cm", "closed_loop_cm", "arm_drift_cm")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def closed_loop_drift(
    policy: Any, task: str, role_config: str, *, episodes: int = 5, max_steps: int = 25
) -> list[DriftStep]:
    """Teacher-forced and closed-loop errors of ``policy`` at every step of the first ``episodes``
    evaluation episodes of ``task`` / ``role_config`` (rows stop where the closed loop or the expert ends; an
    episode the expert itself fails has no path to compare with and is left out with a warning)."""
    import torch

    from biroad.data.seeds import eval_episodes
    from biroad.eval.rollout import policy_batch
    from biroad.sim import constants as C
    from biroad.sim import make, run_expert

    kw = {"role_config": role_config, "cameras": policy.cameras, "image_size": policy.image_size, "point_cloud": False}
    env = make(task, max_steps=max_steps, **kw)
    expert_env = make(task, **kw)  # the expert's own step limit
    rows: list[DriftStep] = []
    try:
        for seed in eval_episodes(task, role_config, episodes):
            expert = run_expert(task, role_config=role_config, seed=seed, env=expert_env)
            if not expert.success:  # no path to compare with (rare: the evaluation seeds are not filtered)
                warnings.warn(
                    f"{task} / {role_config} seed {seed}: the expert fails this episode, so it is not compared",
                    stacklevel=2,
                )
                continue
            seen = [o[C.PROPRIO] for o in expert.observations]

            def predict(obs: dict, history: list, step: int, seed: int = seed, instr: str = expert.instruction):
                gen = torch.Generator().manual_seed(seed * 1000 + step)  # as the evaluation
                batch = policy_batch(obs, history, instr, policy.nhist)
                return policy.predict(batch, generator=gen)[0].double().numpy()

            obs, _ = env.reset(seed=seed)
            history = [obs[C.PROPRIO]] * policy.nhist
            for k, target in enumerate(expert.keyposes):
                teacher = predict(expert.observations[k], [seen[0]] * policy.nhist + seen[1 : k + 1], k)
                closed = predict(obs, history, k)
                to_each = np.linalg.norm(closed[None, :, :3] - expert.keyposes[:, :, :3], axis=-1).max(-1) * 100
                rows.append(
                    DriftStep(
                        task=task,
                        role_config=role_config,
                        seed=int(seed),
                        step=k,
                        teacher_forced_cm=_cm(teacher[:, :3] - target[:, :3]),
                        closed_loop_cm=_cm(closed[:, :3] - target[:, :3]),
                        arm_drift_cm=_cm(obs[C.PROPRIO][:, :3] - seen[k][:, :3]),
                        nearest_step=k if to_each[k] <= to_each.min() else int(to_each.argmin()),  # ties: own
                        nearest_cm=float(to_each.min()),
                    )
                )
                obs, _, terminated, truncated, _ = env.step(closed)
                history.append(obs[C.PROPRIO])
                if terminated or truncated:
                    break
    finally:
        env.close()
        expert_env.close()
    return rows


def _cm(delta: np.ndarray) -> tuple[float, float]:
    d = np.linalg.norm(delta, axis=-1) * 100
    return float(d[0]), float(d[1])


def drift_table(rows: list[DriftStep]) -> str:
    """A Markdown table per task and configuration: per step, medians over episodes of the worse arm."""
    groups: dict[tuple[str, str], dict[int, list[DriftStep]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        groups[(r.task, r.role_config)][r.step].append(r)
    lines = []
    for (task, rc), steps in groups.items():
        n = len({r.seed for rs in steps.values() for r in rs})
        lines += [f"{task} / {rc}: {n} episode(s)", ""]
        lines += ["| step | episodes | teacher-forced | closed loop | arm drift | closed loop nearest |"]
        lines.append("|---|---|---|---|---|---|")
        for k in sorted(steps):
            rs = steps[k]
            cells = [np.median([max(getattr(r, f)) for r in rs]) for f in DriftStep.DISTANCES]
            near = Counter(r.nearest_step for r in rs).most_common(1)[0][0]
            near_cm = np.median([r.nearest_cm for r in rs])
            lines.append(
                f"| k{k} | {len(rs)} | " + " | ".join(f"{c:.1f}" for c in cells) + f" | k{near} ({near_cm:.1f}) |"
            )
        lines.append("")
    lines.append(
        "cells: median over episodes of the worse arm, cm; errors against the expert's keypose at that step. "
        "closed loop nearest: the expert step whose keypose the closed-loop prediction is nearest (most common "
        "over episodes), and the median distance to it; a row whose nearest step is not its own step repeats "
        "or skips a keypose"
    )
    return "\n".join(lines)
