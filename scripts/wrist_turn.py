"""Does the wrist decide? Evaluation episodes played again with each predicted wrist turned to its twin nearest
the expert's.

    OMP_NUM_THREADS=1 python scripts/wrist_turn.py RUN --tasks T [T ...] [--configs reversed] [--episodes 20]
        [--max-steps 25] [--out F.json]

A parallel gripper turned half a turn about its own axis (the hand's z) takes the same grasp: the two fingers
change places. A policy can still tell the two apart, since it reads its own wrist in the proprioception, and
what it does next can depend on which of the two it sent. This plays each evaluation episode twice, in the
evaluation's closed loop (its seeds, noise and step limit): once as ``biroad eval`` does, and once with each arm's
predicted rotation executed as whichever of it and its half-turned twin is nearer the expert's rotation at that
step (the expert's run of the same episode; past the expert's last keypose, as predicted). Positions and grippers
are the policy's. Per task and configuration it prints the successes of both, in how many episodes each arm held
something after its first closed keypose (the grasp took), and how many rotations were turned.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

HALF_TURN = np.array([0.0, 0.0, 1.0, 0.0])  # xyzw: half a turn about the hand's z axis


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The product ``a b`` of two xyzw quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def nearer_twin(q: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, bool]:
    """``q`` or its half-turned twin, whichever is nearer ``reference`` (xyzw), and whether it was turned."""
    twin = quat_mul(q, HALF_TURN)
    if abs(twin @ reference) > abs(q @ reference):
        return twin, True
    return q, False


class _Turner:
    """Wraps a policy's ``select_action`` and ``reset`` for one episode: with ``expert`` keyposes set, each sent
    rotation becomes the twin nearer the expert's at that step."""

    def __init__(self, policy: Any) -> None:
        self.policy, self.select, self.reset = policy, policy.select_action, policy.reset
        self.expert: np.ndarray | None = None
        self.step = self.turned = 0

    def select_action(self, obs: Any, generator: Any = None) -> Any:
        import torch

        out = self.select(obs, generator=generator)
        if self.expert is not None and self.step < len(self.expert):
            out = out.clone()
            for arm in (0, 1):
                q, turned = nearer_twin(out[0, arm, 3:7].double().numpy(), self.expert[self.step, arm, 3:7])
                out[0, arm, 3:7] = torch.from_numpy(q).to(out.dtype)
                self.turned += turned
        self.step += 1
        return out

    def reset_episode(self) -> None:
        self.step = 0
        self.reset()


def wrist_turns(
    checkpoint: Any, task: str, role_config: str, *, episodes: int = 20, max_steps: int | None = None
) -> list[dict[str, Any]]:
    """Per evaluation episode (that the expert succeeds in): the plain closed loop's and the turned one's success
    and first-grasp holds, and how many rotations were turned. ``checkpoint``: a path or a loaded policy."""
    from biroad import constants as C
    from biroad import sim
    from biroad.data.seeds import eval_episodes
    from biroad.eval.drift import FirstClosed
    from biroad.eval.rollout import EpisodeRunner
    from biroad.policies.checkpoint import load_policy

    policy = load_policy(checkpoint).eval() if isinstance(checkpoint, (str, Path)) else checkpoint
    turner = _Turner(policy)
    policy.select_action, policy.reset = turner.select_action, turner.reset_episode
    runner = EpisodeRunner(policy, max_steps=max_steps or C.DEFAULT_MAX_STEPS)
    rows = []
    try:
        for seed in eval_episodes(task, role_config, episodes):
            expert = sim.run_expert(task, role_config=role_config, seed=int(seed))
            if not expert.success:
                continue
            row: dict[str, Any] = {"task": task, "role_config": role_config, "seed": int(seed)}
            for name, reference in (("plain", None), ("turned", expert.keyposes)):
                first = FirstClosed()
                turner.expert, turner.turned = reference, 0
                episode = runner.run(task, role_config, int(seed), on_step=first)
                holds = [h if k is not None else None for k, h in zip(first.step, first.holds, strict=True)]
                row[name] = {"success": bool(episode["success"]), "holds": holds, "turned": turner.turned}
            rows.append(row)
    finally:
        runner.close()
        del policy.select_action, policy.reset  # the class's methods again
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    """A Markdown table, one line per task and configuration."""
    lines = [
        "| task / config | episodes | success: plain / turned | left holds: plain / turned | right holds: plain / "
        "turned | rotations turned |",
        "|---|---|---|---|---|---|",
    ]
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["task"], r["role_config"]), []).append(r)
    for (task, rc), group in groups.items():
        success = [sum(r[n]["success"] for r in group) for n in ("plain", "turned")]
        holds = [[sum(bool(r[n]["holds"][arm]) for r in group) for n in ("plain", "turned")] for arm in (0, 1)]
        turned = sum(r["turned"]["turned"] for r in group)
        cells = [f"{a} / {b}" for a, b in (success, *holds)]
        lines.append(f"| {task} / {rc} | {len(group)} | {' | '.join(cells)} | {turned} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    from biroad.constants import ROLE_CONFIGS

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", help="checkpoint folder, run folder (its best) or best.json/last.json")
    p.add_argument("--tasks", nargs="+", required=True, help="task names")
    p.add_argument("--configs", nargs="+", default=["reversed"], choices=ROLE_CONFIGS)
    p.add_argument("--episodes", type=int, default=20, help="evaluation episodes per task and configuration (20)")
    p.add_argument("--max-steps", type=int, default=None, help="keyposes per episode at most (the evaluation's)")
    p.add_argument("--out", help="also write the rows as JSON here (an existing file is refused)")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes is a number of episodes, at least 1, got {args.episodes}")
    if args.out and Path(args.out).exists():
        p.error(f"{args.out} exists; give another --out (the script never overwrites)")
    import torch

    from biroad.policies.checkpoint import load_policy

    torch.set_num_threads(1)  # as the evaluation's workers: the plain episodes are the evaluation's to the bit
    policy = load_policy(args.checkpoint).eval()
    kw = {"episodes": args.episodes, "max_steps": args.max_steps}
    rows = [r for t in args.tasks for rc in args.configs for r in wrist_turns(policy, t, rc, **kw)]
    print(table(rows))
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
