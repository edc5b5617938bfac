"""Training speed of a policy's ``cpu`` preset under the trainer's speed options, in one run (ratios only).

Builds the same policy (same seed) once per variant — eager, ``channels_last``, ``compile``, both, ``fused`` (AdamW's
fused kernel instead of its loop over parameters; joined with ``+`` to the others) — warms each up
(compiling takes minutes), then times interleaved rounds of training steps (forward, backward, AdamW) on real
batches of a store, and prints steps per second and the ratio to eager (medians over rounds). One thread per
process, as the bench trains (``--jobs 2`` on 2 cores). Run it on an otherwise idle machine.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/train_speed.py --data DIR/train.zarr [--policy flow_actor]
[--variants eager fused channels_last compile compile+channels_last+fused bf16 bf16+channels_last] [--rounds 6]
[--steps 5] [--composition 50_50] [--threads 1]``;
``bf16`` runs the forward pass under ``torch.autocast("cpu", dtype=torch.bfloat16)``.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time

import torch

from biroad.data import KeyposeDataset, collate, to_device
from biroad.policies import make_policy


def step(model, opt, bf16: bool, batch: dict) -> float:
    """One training step; ``bf16``: the forward pass under CPU autocast to bfloat16 (AMX/AVX512-BF16 kernels)."""
    autocast = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
    with autocast:
        loss, _ = model(batch)
    opt.zero_grad()
    loss.backward()
    opt.step()
    return float(loss)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="a training store (e.g. the main-flow pool's train.zarr)")
    p.add_argument("--policy", default="flow_actor")
    p.add_argument("--set", nargs="*", default=["biroad=biroad"], help="policy overrides (default: + BiRoAD)")
    p.add_argument("--variants", nargs="+", default=["eager", "channels_last", "compile", "compile+channels_last"])
    p.add_argument("--rounds", type=int, default=6)
    p.add_argument("--steps", type=int, default=5, help="timed steps per variant and round")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--composition", default="50_50", help="the training composition (a small store: e.g. 4_4)")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    overrides = dict(kv.split("=", 1) for kv in args.set)
    ds = KeyposeDataset(args.data, composition=args.composition)
    instructions = ds.instructions_by_task_id()
    n_batches = len(ds) // args.batch

    def batch(i: int) -> dict:
        start = (i % n_batches) * args.batch
        b = to_device(collate([ds[j] for j in range(start, start + args.batch)]), "cpu", instructions)
        b["generator"] = torch.Generator().manual_seed(i)
        return b

    models = {}
    for name in args.variants:
        torch.manual_seed(0)
        policy = make_policy(args.policy, "cpu", instructions=tuple(instructions), **overrides)
        policy.fit_normalizer(ds.normalizer_stats())
        policy.train()
        if "channels_last" in name:
            policy.to(memory_format=torch.channels_last)
        model = torch.compile(policy) if "compile" in name else policy
        opt = torch.optim.AdamW(policy.parameters(), lr=1e-4, **({"fused": True} if "fused" in name else {}))
        models[name] = (model, opt, "bf16" in name)
        t0 = time.perf_counter()
        for i in range(3):  # warm-up (and compilation)
            step(*models[name], batch(i))
        print(f"{name}: warm-up {time.perf_counter() - t0:.1f} s", flush=True)
    times: dict[str, list[float]] = {n: [] for n in models}
    losses: dict[str, list[float]] = {n: [] for n in models}
    for r in range(args.rounds):
        for name, entry in models.items():
            t0 = time.perf_counter()
            for i in range(args.steps):
                losses[name].append(step(*entry, batch(100 + r * args.steps + i)))
            times[name].append((time.perf_counter() - t0) / args.steps)
    base = statistics.median(times[args.variants[0]])
    print(f"\n{args.policy} cpu preset {overrides}, batch {args.batch}, {args.threads} thread(s):")
    print("| variant | s/step (median) | steps/s | vs " + args.variants[0] + " |")
    print("|---|---|---|---|")
    for name, ts in times.items():
        m = statistics.median(ts)
        print(f"| {name} | {m:.3f} | {1 / m:.2f} | {base / m:.2f}x |")


if __name__ == "__main__":
    main()
