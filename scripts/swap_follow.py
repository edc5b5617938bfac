"""Which target does a checkpoint send each arm's slot to when the sample's arms are swapped?

    OMP_NUM_THREADS=1 python scripts/swap_follow.py RUN --data DATA/val.zarr [--out F.json]

The arm-swap augmentation (``augment="arm_swap"``, the paper's baseline) exchanges the arms' proprioception,
wrist cameras and targets and leaves the rest of the observation (the front camera, the scene's points, the
instruction) as it is, so a swapped sample asks an arm's slot for the other arm's next keypose, told apart from an
unswapped one only by what was swapped. This predicts every row of a store twice, as it is and swapped (every row,
``biroad.data.augment.swap_arms``), and prints per family, for each arm's slot, which of the two arms' next
keyposes the prediction lands nearer (positions): its own (the slot's, unswapped) or the other's (what a swapped
sample trains it towards), and how often it is within 5 cm of neither.

Read for a model trained without the augmentation: slots that keep their own targets on swapped inputs mean the
model tells its arms apart by the slot and the scene, not by the swapped inputs, so arm-swap training gives the
same slot-and-scene two different targets. Read for a model trained with it: on unswapped inputs, a model that
learned the swap goes to its own targets; one that learned a mixture of the two goes to the other arm's targets
about as often as to its own (or between them: near neither).
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np


class _Swapped:
    """Every sample of ``data`` with its arms swapped (what ``iter_batches`` reads of a dataset)."""

    def __init__(self, data: Any) -> None:
        self.data = data

    def __len__(self) -> int:
        return len(self.data)

    def __getitem__(self, i: int) -> dict[str, Any]:
        from biroad.data.augment import swap_arms

        return swap_arms(self.data[i], self.data.cameras)

    def instructions_by_task_id(self) -> list[str]:
        return self.data.instructions_by_task_id()


def follow(run: str, store: str, *, batch_size: int = 32, seed: int = 0) -> dict[str, Any]:
    """Per family and input (``as is``, ``swapped``): the fraction of arm slots whose predicted next position lies
    nearer its own target than the other arm's, nearer the other's, within 5 cm of neither, and the median
    distances (cm)."""
    import torch

    from biroad.data import KeyposeDataset, iter_batches, open_dataset
    from biroad.policies.checkpoint import load_policy

    policy = load_policy(run).eval()
    st = open_dataset(store)
    data = KeyposeDataset.whole_store(st, list(st.tasks))
    dist: dict[tuple[str, str], list[np.ndarray]] = defaultdict(list)  # (task, input) -> (n, 2 slots, 2 targets)
    for name, source in (("as is", data), ("swapped", _Swapped(data))):
        gen = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            for plain, batch in zip(
                iter_batches(data, batch_size, torch.device("cpu")),
                iter_batches(source, batch_size, torch.device("cpu")),
                strict=True,
            ):
                policy.reset()
                pos = policy.predict(batch, generator=gen)[:, 0, :, :3].numpy()  # (B, 2, 3): each slot's next
                targets = plain["action"][:, 0, :, :3].numpy()  # (B, 2, 3): the unswapped targets, by arm
                own = np.linalg.norm(pos - targets, axis=-1)  # slot k to arm k's target
                other = np.linalg.norm(pos - targets[:, ::-1], axis=-1)  # slot k to the other arm's target
                d = np.stack([own, other], axis=-1)  # (B, 2, 2)
                for i, t in enumerate(plain["task_id"].tolist()):
                    dist[(st.tasks[t], name)].append(d[i])
    out: dict[str, Any] = {"run": str(run), "store": str(store), "families": {}}
    for (task, name), ds in sorted(dist.items()):
        d = np.stack(ds).reshape(-1, 2)  # every slot of every row: (own, other)
        out["families"].setdefault(task, {})[name] = {
            "slots": len(d),
            "nearer_own": float((d[:, 0] < d[:, 1]).mean()),
            "nearer_other": float((d[:, 1] <= d[:, 0]).mean()),
            "near_neither": float((d.min(axis=1) > 0.05).mean()),
            "median_own_cm": float(100 * np.median(d[:, 0])),
            "median_other_cm": float(100 * np.median(d[:, 1])),
        }
    for name in ("as is", "swapped"):
        rows = [v[name] for v in out["families"].values()]
        n = sum(r["slots"] for r in rows)
        out.setdefault("all", {})[name] = {
            k: sum(r[k] * r["slots"] for r in rows) / n for k in ("nearer_own", "nearer_other", "near_neither")
        }
    return out


def table(result: dict[str, Any]) -> str:
    lines = [
        "| family | input | slots | nearer its own target | nearer the other arm's | within 5 cm of neither | "
        "median to own / other (cm) |",
        "|---|---|---|---|---|---|---|",
    ]
    for task, per in result["families"].items():
        for name, r in per.items():
            lines.append(
                f"| {task} | {name} | {r['slots']} | {100 * r['nearer_own']:.1f}% | {100 * r['nearer_other']:.1f}% | "
                f"{100 * r['near_neither']:.1f}% | {r['median_own_cm']:.1f} / {r['median_other_cm']:.1f} |"
            )
    for name, r in result["all"].items():
        lines.append(
            f"| all | {name} | | {100 * r['nearer_own']:.1f}% | {100 * r['nearer_other']:.1f}% | "
            f"{100 * r['near_neither']:.1f}% | |"
        )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", help="a run folder or checkpoint")
    p.add_argument("--data", required=True, help="a held-out store (<pool>/val.zarr)")
    p.add_argument("--seed", type=int, default=0, help="the flow's noise seed")
    p.add_argument("--out", default=None, help="also write the numbers as JSON here (never over a file)")
    args = p.parse_args()
    result = follow(args.run, args.data, seed=args.seed)
    print(table(result))
    if args.out:
        out = Path(args.out)
        if out.exists():
            raise SystemExit(f"{out} exists; give another --out")
        out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
