"""Demonstration data: collection speed, store size, DataLoader throughput (one run, this machine).

Prints
  * collection episodes per minute with 1 and with 2 worker processes (default cameras, 128 x 128),
  * store bytes per episode and per keypose row,
  * training samples per second through a ``torch.utils.data.DataLoader`` with 0 and 2 workers.

Usage: ``python benchmarks/data_speed.py [--episodes 6] [--tasks handover pick_up_plate]``
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch

from biroad.data import CollectConfig, KeyposeDataset, collect, open_dataset, store_path


def du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def loader_rate(ds: KeyposeDataset, workers: int, batch: int, seconds: float = 6.0) -> float:
    loader = torch.utils.data.DataLoader(
        ds,
        batch_size=batch,
        shuffle=True,
        num_workers=workers,
        persistent_workers=workers > 0,
        drop_last=True,
    )
    n, t0, started = 0, None, False
    while True:
        for b in loader:
            if not started:  # the first batch includes the workers' start-up
                started, t0 = True, time.perf_counter()
                continue
            n += b["rgb"].shape[0]
            if time.perf_counter() - t0 > seconds:
                return n / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=6, help="train episodes per task and configuration")
    parser.add_argument("--tasks", nargs="+", default=["handover", "pick_up_plate"])
    parser.add_argument("--batch", type=int, default=64)
    args = parser.parse_args()
    print(
        f"torch {torch.__version__}, {os.cpu_count()} CPUs; {args.tasks}, {args.episodes} episodes per "
        "task and configuration, cameras front/wrist_left/wrist_right at 128x128"
    )
    with tempfile.TemporaryDirectory() as tmp:
        rates = {}
        for workers in (1, 2):
            out = Path(tmp) / f"w{workers}"
            cfg = CollectConfig(
                tasks=tuple(args.tasks),
                out=out,
                train_episodes=args.episodes,
                val_episodes=0,
                workers=workers,
                splits=("train",),
            )
            t0 = time.perf_counter()
            collect(cfg, progress=False)
            dt = time.perf_counter() - t0
            n = open_dataset(store_path(out, "train"), check_values=False).num_episodes
            rates[workers] = 60 * n / dt
            print(
                f"collection, {workers} worker(s): {n} episodes in {dt:.1f} s = {rates[workers]:.0f} episodes/min "
                "(process start-up included)"
            )
        print(f"  speed-up with 2 workers: {rates[2] / rates[1]:.2f}x")
        path = store_path(Path(tmp) / "w1", "train")
        store = open_dataset(path)
        size = du(path)
        print(
            f"store: {size / store.num_episodes / 1e6:.2f} MB per episode, {size / store.num_rows / 1e3:.0f} kB "
            f"per keypose row ({store.num_rows / store.num_episodes:.1f} rows per episode)"
        )
        n_each = args.episodes
        ds = KeyposeDataset(store, composition=f"{n_each}_{n_each}")
        for workers in (0, 2):
            print(
                f"DataLoader, batch {args.batch}, {workers} workers: {loader_rate(ds, workers, args.batch):,.0f} "
                "samples/s"
            )


if __name__ == "__main__":
    main()
