"""Training step cost of every registered policy at a preset, on real batches, in one run (ratios only).

    OMP_NUM_THREADS=1 python benchmarks/step_cost.py --data DIR/train.zarr [--policies flow_actor pi0 act dp3 peract2]
        [--preset cpu] [--rounds 3] [--steps 3] [--composition 5_5]

A policy may carry config overrides, to time variants against each other: ``dp3 dp3:point_cache_mb=0``.

Builds each policy as the trainer does (its config from the store's cameras, image size and history; its preset's
batch size; its action horizon for the data), fits its normaliser, warms it up, then times interleaved rounds of
training steps (forward, backward, AdamW) and prints the median seconds per step, the ratio to the first policy,
and what the preset's default steps come to at that rate: the hours one training of the bench takes (one
thread, as the bench trains two side by side on 2 cores). Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from biroad.data import KeyposeDataset, collate, open_dataset, to_device
from biroad.policies import get_policy, list_policies


def parse_spec(spec: str) -> tuple[str, dict]:
    """``"dp3"`` or ``"dp3:point_cache_mb=0,num_points=256"``: a policy and config overrides (numbers as numbers)."""
    name, _, rest = spec.partition(":")
    overrides = {}
    for item in filter(None, rest.split(",")):
        key, _, value = item.partition("=")
        try:
            overrides[key] = int(value)
        except ValueError:
            try:
                overrides[key] = float(value)
            except ValueError:
                overrides[key] = value
    return name, overrides


def build(spec: str, preset: str, data: str, composition: str = "5_5"):
    store = open_dataset(data, check_values=False)
    name, overrides = parse_spec(spec)
    entry = get_policy(name)
    instructions = tuple(sorted(set(store.attrs.get("instructions", {}).values())))
    config = entry.make_config(
        preset,
        cameras=tuple(store.settings.cameras),
        image_size=store.settings.image_size,
        nhist=store.settings.nhist,
        instructions=instructions,
        **overrides,
    )
    horizon = entry.data_spec(config).action_horizon
    ds = KeyposeDataset(store, composition=composition, validate=False, action_horizon=horizon)  # small: in memory
    torch.manual_seed(0)
    policy = entry.policy(config)
    policy.fit_normalizer(ds.normalizer_stats())
    policy.train()
    defaults = entry.training_defaults(preset)
    return policy, ds, defaults


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="a training store (e.g. the main-flow pool's train.zarr)")
    p.add_argument("--policies", nargs="+", default=None, help="default: every registered policy")
    p.add_argument("--preset", default="cpu")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=3, help="timed steps per policy and round")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--composition", default="5_5", help="the rows the batches come from (a small store: e.g. 4_4)")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    names = args.policies or list_policies()
    runs = {}
    for name in names:
        policy, ds, defaults = build(name, args.preset, args.data, args.composition)
        instructions = ds.instructions_by_task_id()
        b = defaults.batch_size
        n_batches = len(ds) // b

        def batch(i: int, ds=ds, b=b, n=n_batches, instructions=instructions) -> dict:
            start = (i % n) * b
            out = to_device(collate([ds[j] for j in range(start, start + b)]), "cpu", instructions)
            out["generator"] = torch.Generator().manual_seed(i)
            return out

        opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)
        runs[name] = (policy, opt, batch, defaults)
        t0 = time.perf_counter()
        for i in range(2):
            step(policy, opt, batch(i))
        params = sum(t.numel() for t in policy.parameters())
        print(f"{name}: {params:,} parameters, batch {b}, warm-up {time.perf_counter() - t0:.1f} s", flush=True)
    times: dict[str, list[float]] = {n: [] for n in runs}
    for r in range(args.rounds):
        for name, (policy, opt, batch, _) in runs.items():
            batches = [batch(100 + r * args.steps + i) for i in range(args.steps)]  # data outside the timing
            t0 = time.perf_counter()
            for b in batches:
                step(policy, opt, b)
            times[name].append((time.perf_counter() - t0) / args.steps)
    base = statistics.median(times[names[0]])
    print(f"\n{args.preset} preset, {args.threads} thread(s), data {args.data}:")
    print(f"| policy | batch | s/step (median) | vs {names[0]} | default steps | hours per training |")
    print("|---|---|---|---|---|---|")
    for name, ts in times.items():
        m, d = statistics.median(ts), runs[name][3]
        print(f"| {name} | {d.batch_size} | {m:.3f} | {m / base:.2f}x | {d.steps} | {d.steps * m / 3600:.2f} |")


def step(policy, opt, batch: dict) -> None:
    loss, _ = policy.compute_loss(batch)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()


if __name__ == "__main__":
    main()
