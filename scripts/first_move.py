"""Does a checkpoint start each episode? Its first keypose, arm by arm, against where the arm is.

    OMP_NUM_THREADS=1 python scripts/first_move.py RUN --data DATA/val.zarr [--tasks T ...] [--out F.json]

The first keypose of an episode is where a role shows first: in most families one arm sets off for a part of the
scene and the other stays where it is, and which arm does which is read from the scene (the configuration). A
policy that keeps both arms where they are at that keypose never starts in closed loop: every keypose it predicts
again from the same observation is the same, and the episode times out without a part touched. This predicts the
first keypose of every episode of a store (teacher-forced: the store's first observation) and prints per family,
configuration and arm the median distance of the prediction to the arm's current position and to its target, and,
over the arms that must move (their target at least ``--move`` from where they are), how often the prediction
stays within ``--move`` of the current position instead (*stays*). For a policy with voxel heat maps (PerAct2:
``heatmaps``), also the median over those arms of the heat map's probability within ``RADIUS`` voxels of the
target and of where the arm is: does the model know where to go, and is it only outvoted by staying?
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from biroad.roles import ARMS

RADIUS = 2  # voxels (per axis) around a position that count as near it, for heat-map policies


class _FirstRows:
    """The rows of ``data`` that open an episode (what ``iter_batches`` reads of a dataset)."""

    def __init__(self, data: Any) -> None:
        self.data = data
        self.rows = [i for i in range(len(data)) if int(data[i]["step"]) == 0]

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict[str, Any]:
        return self.data[self.rows[i]]

    def instructions_by_task_id(self) -> list[str]:
        return self.data.instructions_by_task_id()


def first_moves(checkpoint: str, store: str, tasks: list[str] | None = None, move: float = 0.05, seed: int = 0):
    """Per family, configuration and arm: the first keypose's distances (cm) and how often a moving arm stays."""
    import torch

    from biroad.data import KeyposeDataset, iter_batches, open_dataset
    from biroad.policies.checkpoint import load_policy
    from biroad.roles import ROLE_CONFIGS

    policy = load_policy(checkpoint).eval()
    st = open_dataset(store)
    tasks = list(tasks) if tasks else list(st.tasks)
    missing = [t for t in tasks if t not in st.tasks]
    if missing:
        raise ValueError(f"tasks {missing} are not in {store} (it holds {list(st.tasks)})")
    data = _FirstRows(KeyposeDataset.whole_store(st, tasks))
    gen = torch.Generator().manual_seed(seed)
    heat = hasattr(policy, "heatmaps")
    found: dict[tuple[str, str, str], list[tuple[float, ...]]] = defaultdict(list)
    with torch.no_grad():
        for b in iter_batches(data, 32, torch.device("cpu")):
            pred = policy.predict(b, generator=gen)[:, 0, :, :3]
            target = b["action"][:, 0, :, :3].float()
            current = b["proprio"][:, -1, :, :3].float()
            to_current = (pred - current).norm(dim=-1)
            to_target = (pred - target).norm(dim=-1)
            needed = (target - current).norm(dim=-1)
            if heat:
                probs = policy.heatmaps(b)  # (B, 2, voxels)
                near = torch.stack([_mass_near(policy, probs, target), _mass_near(policy, probs, current)], -1)
            for i in range(len(pred)):
                task, rc = st.tasks[int(b["task_id"][i])], ROLE_CONFIGS[int(b["role_config"][i])]
                for a, arm in enumerate(ARMS):
                    row = (float(to_current[i, a]), float(to_target[i, a]), float(needed[i, a]))
                    found[task, rc, arm].append(row + (tuple(near[i, a].tolist()) if heat else ()))
    families: dict[str, dict[str, dict[str, dict[str, Any]]]] = defaultdict(lambda: defaultdict(dict))
    for (task, rc, arm), rows in sorted(found.items()):
        arr = np.asarray(rows)
        moving = arr[:, 2] >= move
        entry = families[task][rc][arm] = {
            "episodes": len(rows),
            "to_current_cm": round(float(np.median(arr[:, 0])) * 100, 2),
            "to_target_cm": round(float(np.median(arr[:, 1])) * 100, 2),
            "target_to_current_cm": round(float(np.median(arr[:, 2])) * 100, 2),
            "moving": int(moving.sum()),
            "stays": round(float((arr[moving, 0] < move).mean()), 4) if moving.any() else None,
        }
        if heat:  # over the arms that must move
            for col, where in ((3, "target"), (4, "current")):
                entry[f"heat_near_{where}"] = round(float(np.median(arr[moving, col])), 4) if moving.any() else None
    return {"checkpoint": str(checkpoint), "store": str(store), "move_m": move, "families": families}


def _mass_near(policy: Any, probs: Any, xyz: Any) -> Any:
    """The heat maps' probability ``(B, 2)`` within ``RADIUS`` voxels (per axis) of each arm's position ``xyz``."""
    cells = policy.voxel_cells  # (voxels, 3), in the heat maps' order
    centre = cells[policy.voxel_of(xyz)]  # (B, 2, 3)
    near = None  # (B, 2, voxels), axis by axis: no (B, 2, voxels, 3) tensor at a large grid
    for axis in range(3):
        inside = (cells[:, axis] - centre[..., axis, None]).abs() <= RADIUS
        near = inside if near is None else near & inside
    return (probs * near).sum(-1)


def table(result: dict[str, Any]) -> str:
    """A Markdown table: one line per family, configuration and arm."""
    rows = [r for per in result["families"].values() for arms in per.values() for r in arms.values()]
    heat = any("heat_near_target" in r for r in rows)
    extra = " heat near its target | heat near where it is |" if heat else ""
    lines = [
        "| family | config | arm | to where it is (cm) | to its target (cm) | target from where it is (cm) | stays |"
        + extra,
        "|---|---|---|---|---|---|---|" + "---|---|" * heat,
    ]
    for task, per in result["families"].items():
        for rc, arms in per.items():
            for arm, r in arms.items():
                stays = "—" if r["stays"] is None else f"{r['stays']:.0%} of {r['moving']}"
                cells = [r.get(f"heat_near_{w}") for w in ("target", "current")] if heat else []
                lines.append(
                    f"| {task} | {rc} | {arm} | {r['to_current_cm']:.1f} | {r['to_target_cm']:.1f} | "
                    f"{r['target_to_current_cm']:.1f} | {stays} |"
                    + "".join(" — |" if c is None else f" {c:.3f} |" for c in cells)
                )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", help="checkpoint folder, run folder (its best) or best.json/last.json")
    p.add_argument("--data", required=True, help="demonstration store, e.g. DIR/val.zarr")
    p.add_argument("--tasks", nargs="+", help="default: every task in the store")
    p.add_argument("--move", type=float, default=0.05, help="m: an arm moves when its target is this far (0.05)")
    p.add_argument("--out", help="also write the numbers as JSON here (an existing file is refused)")
    args = p.parse_args(argv)
    if args.move <= 0:
        p.error(f"--move is a distance in metres above 0, got {args.move}")
    if args.out and Path(args.out).exists():
        p.error(f"{args.out} exists; give another --out (the script never overwrites)")
    result = first_moves(args.checkpoint, args.data, args.tasks, args.move)
    print(table(result))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
