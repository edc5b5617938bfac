"""How far off its grasp keypose may a hand be and still take a part on a joint? Prints a table per task.

For each task whose expert grasps a part on a hinge or a slide (a door's handle, the drawer, the shoebox's
lid), the expert plays the first evaluation episodes up to that grasp; the grasp keypose is then moved by an
offset along one axis of the gripper's frame (y: the fingers' travel; x: across it; z: the approach, + is
deeper), and the cell counts the episodes in which the arm holds the part afterwards. ``--rule both_pads``
measures the rule the simulator had before parts on joints were taken by a hand slightly off them (both finger
pads must touch; see ``biroad.sim.grasp``), for comparison.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/grasp_tolerance.py [--tasks T ...] [--episodes 3] [--rule both_pads]``
"""

from __future__ import annotations

import argparse

import numpy as np

from biroad import sim
from biroad.data import eval_episodes
from biroad.sim.geometry import quat_to_mat
from biroad.sim.grasp import GraspManager

OFFSETS_CM = (-2.5, -1.5, -1.0, -0.5, 0.5, 1.0, 1.5, 2.5)


def first_part_grasp(env, keyposes: np.ndarray, seed: int) -> tuple[int, int] | None:
    """``(step, arm)`` of the expert's first grasp of a part on a joint in episode ``seed``, if any."""
    env.reset(seed=seed)
    for k, action in enumerate(keyposes):
        before = list(env.sim.grasp.holding)
        env.step(action)
        for arm in (0, 1):
            body = env.sim.grasp.holding[arm]
            if body is not None and before[arm] is None and env.sim.grasp.articulated[body]:
                return k, arm
    return None


def tolerance(task: str, role_config: str, episodes: int) -> dict[str, list[int]] | None:
    """Per gripper axis, the episodes holding the part after the grasp keypose moved by each of ``OFFSETS_CM``."""
    env = sim.make(task, role_config=role_config, cameras=())
    try:
        runs = []
        for seed in (int(s) for s in eval_episodes(task, role_config, episodes)):
            expert = sim.run_expert(task, role_config=role_config, seed=seed, env=env)
            grasp = first_part_grasp(env, expert.keyposes, seed) if expert.success else None
            if grasp is not None:
                runs.append((seed, expert.keyposes, *grasp))
        if not runs:
            return None
        table = {}
        for axis, name in enumerate("xyz"):
            held = []
            for off in OFFSETS_CM:
                n = 0
                for seed, keyposes, k, arm in runs:
                    env.reset(seed=seed)
                    for action in keyposes[:k]:
                        env.step(action)
                    moved = keyposes[k].copy()
                    moved[arm, :3] += quat_to_mat(moved[arm, 3:7]) @ (np.eye(3)[axis] * off / 100)
                    env.step(moved)
                    n += env.sim.grasp.holding[arm] is not None
                held.append(n)
            table[name] = held
        table["episodes"] = [len(runs)]
        return table
    finally:
        env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=None, help="default: every registered task")
    ap.add_argument("--config", default="base", choices=("base", "reversed"))
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--rule", default="today", choices=("today", "both_pads"))
    args = ap.parse_args()
    if args.rule == "both_pads":
        GraspManager.closed_on = GraspManager.touched_by_both_fingers  # the earlier rule, for comparison
    print(f"rule: {args.rule}; {args.config}; cells: episodes holding the part / episodes\n")
    print("| task | axis | " + " | ".join(f"{o:+.1f} cm" for o in OFFSETS_CM) + " |")
    print("|---|---|" + "---|" * len(OFFSETS_CM))
    for task in args.tasks or sim.list_tasks():
        table = tolerance(task, args.config, args.episodes)
        if table is None:
            print(f"| {task} | - | no grasp of a part on a joint |" + " |" * (len(OFFSETS_CM) - 1))
            continue
        n = table.pop("episodes")[0]
        for axis, held in table.items():
            label = {"x": "x (across)", "y": "y (fingers' travel)", "z": "z (deeper +)"}[axis]
            print(f"| {task} | {label} | " + " | ".join(f"{h}/{n}" for h in held) + " |")


if __name__ == "__main__":
    main()
