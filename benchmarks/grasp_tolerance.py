"""How far off its grasp keypose may a hand be and still take a part? Prints a table per task.

For each task whose expert grasps a part on a hinge or a slide (a door's handle, the drawer, the shoebox's
lid), the expert plays the first evaluation episodes up to that grasp; the grasp keypose is then moved by an
offset along one axis of the gripper's frame (y: the fingers' travel; x: across it; z: the approach, + is
deeper), and the cell counts the episodes in which the arm holds the part afterwards. ``--rule both_pads``
measures the rule the simulator had before parts on joints were taken by a hand slightly off them (both finger
pads must touch; see ``biroad.sim.grasp``), for comparison. ``--parts free`` measures the first grasp of a free
object instead (a shoe, the tray, a bottle): free objects need both pads, so this shows whether the pads close on
the object's sides (tolerance along the fingers' travel, none far above) or stand on it.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/grasp_tolerance.py [--tasks T ...] [--episodes 3] [--rule both_pads]
[--parts joint|free]``
"""

from __future__ import annotations

import argparse

import numpy as np

from biroad import sim
from biroad.data import eval_episodes
from biroad.sim.geometry import quat_to_mat
from biroad.sim.grasp import GraspManager

OFFSETS_CM = (-2.5, -1.5, -1.0, -0.5, 0.5, 1.0, 1.5, 2.5)


def first_part_grasp(env, keyposes: np.ndarray, seed: int, jointed: bool = True) -> tuple[int, int] | None:
    """``(step, arm)`` of the expert's first grasp of a part on a joint (``jointed``; else of a free object) in
    episode ``seed``, if any."""
    env.reset(seed=seed)
    for k, action in enumerate(keyposes):
        before = list(env.sim.grasp.holding)
        env.step(action)
        for arm in (0, 1):
            body = env.sim.grasp.holding[arm]
            if body is not None and before[arm] is None and bool(env.sim.grasp.articulated[body]) == jointed:
                return k, arm
    return None


def tolerance(task: str, role_config: str, episodes: int, jointed: bool = True) -> dict[str, list[int]] | None:
    """Per gripper axis, the episodes holding the part after the grasp keypose moved by each of ``OFFSETS_CM``."""
    env = sim.make(task, role_config=role_config, cameras=())
    try:
        runs = []
        for seed in (int(s) for s in eval_episodes(task, role_config, episodes)):
            expert = sim.run_expert(task, role_config=role_config, seed=seed, env=env)
            grasp = first_part_grasp(env, expert.keyposes, seed, jointed) if expert.success else None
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
    ap.add_argument("--parts", default="joint", choices=("joint", "free"), help="parts on a joint, or free objects")
    args = ap.parse_args()
    jointed = args.parts == "joint"
    what = "a part on a joint" if jointed else "a free object"
    if args.rule == "both_pads":
        GraspManager.closed_on = GraspManager.touched_by_both_fingers  # the earlier rule, for comparison
    print(f"rule: {args.rule}; {args.config}; first grasp of {what}; cells: episodes holding it / episodes\n")
    print("| task | axis | " + " | ".join(f"{o:+.1f} cm" for o in OFFSETS_CM) + " |")
    print("|---|---|" + "---|" * len(OFFSETS_CM))
    for task in args.tasks or sim.list_tasks():
        table = tolerance(task, args.config, args.episodes, jointed)
        if table is None:
            print(f"| {task} | - | no grasp of {what} |" + " |" * (len(OFFSETS_CM) - 1))
            continue
        n = table.pop("episodes")[0]
        for axis, held in table.items():
            label = {"x": "x (across)", "y": "y (fingers' travel)", "z": "z (deeper +)"}[axis]
            print(f"| {task} | {label} | " + " | ".join(f"{h}/{n}" for h in held) + " |")


if __name__ == "__main__":
    main()
