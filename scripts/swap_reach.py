"""Can an arm reach the other arm's targets? What the arm-swap augmentation asks of this workcell.

    OMP_NUM_THREADS=1 python scripts/swap_reach.py DATA/val.zarr [--rows 400] [--seed 0]

A swapped sample (``augment="arm_swap"``, the paper's baseline) trains each arm's slot on the other arm's next
keypose. For a seeded sample of a store's rows this solves, for each arm's next keypose, the inverse kinematics of
that arm (the expert's own target: reachable by construction) and of the other arm (what the swapped sample asks)
with the executor's solver and tolerances (4 mm, 2 degrees, the fixed restarts), and prints the fraction reached
per family. The two arms stand side by side at y = +-0.35 m facing +x, as PerAct2's.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import numpy as np

from biroad.data import open_dataset
from biroad.sim import constants as C
from biroad.sim.geometry import quat_to_mat
from biroad.sim.ik import ArmIK
from biroad.sim.panda import HOME_QPOS


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("store", help="a keypose store (e.g. the main-flow pool's val.zarr)")
    p.add_argument("--rows", type=int, default=400, help="rows sampled (seeded)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    store = open_dataset(args.store, check_values=False)
    action = store.read("action")[:, 0]  # (N, 2, 8): the next keypose of both arms
    task_of = np.zeros(store.num_rows, dtype=int)
    for task_id, _, _, start, n in store.episodes():
        task_of[start : start + n] = task_id
    arms = [ArmIK((C.ARM_BASE_X, sign * C.ARM_BASE_Y, C.TABLE_TOP_Z)) for sign in (1.0, -1.0)]  # left, right
    rows = np.random.default_rng(args.seed).choice(store.num_rows, size=min(args.rows, store.num_rows), replace=False)
    reached: dict[str, list[tuple[bool, bool]]] = defaultdict(list)
    t0 = time.perf_counter()
    for r in rows:
        for arm in (0, 1):
            pos, rot = action[r, arm, :3], quat_to_mat(action[r, arm, 3:7])
            own = arms[arm].solve_global(pos, rot, HOME_QPOS).converged
            other = arms[1 - arm].solve_global(pos, rot, HOME_QPOS).converged
            reached[store.tasks[task_of[r]]].append((own, other))
    print(f"{len(rows)} rows of {args.store} (seed {args.seed}), {time.perf_counter() - t0:.0f} s")
    print("| family | keyposes | reached by its own arm | reached by the other arm (a swapped sample's target) |")
    print("|---|---|---|---|")
    for task in sorted(reached):
        v = np.array(reached[task])
        print(f"| {task} | {len(v)} | {100 * v[:, 0].mean():.1f}% | {100 * v[:, 1].mean():.1f}% |")
    v = np.array([x for xs in reached.values() for x in xs])
    print(f"| all | {len(v)} | {100 * v[:, 0].mean():.1f}% | {100 * v[:, 1].mean():.1f}% |")


if __name__ == "__main__":
    main()
