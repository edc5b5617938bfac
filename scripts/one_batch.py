"""Can a policy fit one batch? Trains on the same batch over and over and prints its losses.

A policy whose loss does not fall on one batch it sees again and again has a wiring problem (targets, indices,
a head that cannot reach them); one that fits it but not the pool is short of steps, data or the right inductive
bias. The optimiser, schedule and preset are the trainer's (``TrainConfig``); ``--set`` changes the policy's config
(e.g. ``aug_translation=0 aug_yaw=0`` to take PerAct2's SE(3) augmentation away)::

    OMP_NUM_THREADS=1 python scripts/one_batch.py --data R/main-flow/data/train.zarr --policy peract2 \\
        --tasks handover --steps 300 --set aug_translation=0 aug_yaw=0

It writes a scratch run folder (``--out``, default a temporary one) and prints a JSON line every ``--every`` steps.

``--target-entropy DRAWS`` (a policy with a voxel heat map and an SE(3) augmentation: PerAct2) first prints what the
translation cross-entropy could reach on this batch without reading the scene, from the augmentation alone (no
model): over DRAWS draws of it, the entropy of where the moved targets fall (``scene_blind``: one heat map for every
sample) and its mean per sample and arm (``per_sample``: a heat map that knows the sample, not the draw), beside
the uniform heat map's ``ln G^3``. ``--steps 0`` prints only that.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path


def _entropy(counts) -> float:
    p = counts[counts > 0] / counts.sum()
    return float(-(p * p.log()).sum())


def target_entropy(policy, batch, draws: int, seed: int) -> dict[str, float]:
    """The cross-entropies a heat map could reach on ``batch`` without reading the scene (see the module docstring)."""
    import torch

    if not (hasattr(policy, "_augment") and hasattr(policy, "voxel_of")):
        raise SystemExit(f"--target-entropy: {type(policy).__name__} has no voxel heat map under an augmentation")
    target = batch["action"][:, 0].float()  # (B, 2, 8)
    points, _, proprio = policy._inputs(batch)
    cells = policy.config.grid**3
    gen = torch.Generator().manual_seed(seed)
    hits = torch.zeros(target.shape[0] * 2, cells)
    for _ in range(draws):
        _, _, moved = policy._augment(points[:, :1], proprio, target[:, None], gen)
        voxels = policy.voxel_of(moved[:, 0, :, :3]).flatten()  # (B * 2,)
        hits[torch.arange(voxels.numel()), voxels] += 1
    per_sample = sum(_entropy(row) for row in hits) / hits.shape[0]
    return {
        "draws": draws,
        "uniform": round(math.log(cells), 4),
        "scene_blind": round(_entropy(hits.sum(0)), 4),
        "per_sample": round(per_sample, 4),
    }


def main() -> None:
    from biroad.cli.main import _settings
    from biroad.train import TrainConfig, Trainer

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="a training store (<pool>/train.zarr)")
    p.add_argument("--policy", default="flow_actor")
    p.add_argument("--preset", default="cpu")
    p.add_argument("--tasks", nargs="+", default=None)
    p.add_argument("--composition", default="50_50")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--every", type=int, default=25)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", help="policy config overrides")
    p.add_argument("--out", default=None, help="scratch run folder (default: a temporary one); must not hold a run")
    p.add_argument("--target-entropy", type=int, default=0, metavar="DRAWS", help="first print the heat map's bounds")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = TrainConfig(
            data=args.data,
            out=args.out or str(Path(tmp) / "run"),
            policy=args.policy,
            preset=args.preset,
            policy_overrides=_settings(args.set),
            composition=args.composition,
            tasks=tuple(args.tasks) if args.tasks else None,
            steps=args.steps,
            seed=args.seed,
            progress=False,
        )
        trainer = Trainer(cfg)
        try:
            batch = next(trainer.batches())
            if args.target_entropy:
                bounds = target_entropy(trainer.policy, batch, args.target_entropy, args.seed)
                print(json.dumps({"target_entropy": bounds}))
            trainer.policy.train()
            t0 = time.perf_counter()
            for step in range(1, args.steps + 1):
                info = trainer.train_step(trainer.policy, dict(batch), False)
                if step == 1 or step % args.every == 0 or step == args.steps:
                    losses = {k: round(v, 4) for k, v in info.items() if k.startswith("loss")}
                    print(json.dumps({"step": step, "seconds": round(time.perf_counter() - t0, 1), **losses}))
        finally:
            trainer.release()


if __name__ == "__main__":
    main()
