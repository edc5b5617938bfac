"""Can a policy fit one batch? Trains on the same batch over and over and prints its losses.

A policy whose loss does not fall on one batch it sees again and again has a wiring problem (targets, indices,
a head that cannot reach them); one that fits it but not the pool is short of steps, data or the right inductive
bias. The optimiser, schedule and preset are the trainer's (``TrainConfig``); ``--set`` changes the policy's config
(e.g. ``aug_translation=0 aug_yaw=0`` to take PerAct2's SE(3) augmentation away)::

    OMP_NUM_THREADS=1 python scripts/one_batch.py --data R/main-flow/data/train.zarr --policy peract2 \\
        --tasks handover --steps 300 --set aug_translation=0 aug_yaw=0

It writes a scratch run folder (``--out``, default a temporary one) and prints a JSON line every ``--every`` steps.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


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
