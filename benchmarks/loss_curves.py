"""Do two training runs follow the same loss curve? (A speed option must not change what the trainer learns.)

    python benchmarks/loss_curves.py RUN_A RUN_B [--bin 250] [--upto 2000]

Reads each run's ``metrics.jsonl`` and prints, per bin of steps, the mean training loss of each run, the difference
B - A relative to A, and the spread within the bin (the standard deviation of A's logged losses, over sqrt of their
count: the noise a mean of the bin carries), then their validation figures at the steps both logged, and the
seconds per step of each. Two runs with the same seed whose differences stay within a few bin-noises have the
same curve within noise; a speed option that rounds differently cannot be bit-identical, so this is the test.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path


def read(run: Path, upto: int) -> list[dict]:
    path = run / "metrics.jsonl"
    if not path.is_file():
        raise SystemExit(f"{path} does not exist: give a training run folder (biroad train --out RUN)")
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [r for r in rows if r["step"] <= upto]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--bin", type=int, default=250, help="steps per bin (default %(default)s)")
    p.add_argument("--upto", type=int, default=2000, help="last step compared (default %(default)s)")
    args = p.parse_args()
    ra, rb = read(args.a, args.upto), read(args.b, args.upto)
    print(f"A = {args.a}\nB = {args.b}\n")
    print("| steps | loss A | loss B | (B - A) / A | bin noise of A | |B - A| / noise |")
    print("|---|---|---|---|---|---|")
    worst = 0.0
    for lo in range(0, args.upto, args.bin):
        la = [r["train/loss"] for r in ra if lo < r["step"] <= lo + args.bin and "train/loss" in r]
        lb = [r["train/loss"] for r in rb if lo < r["step"] <= lo + args.bin and "train/loss" in r]
        if not la or not lb:
            continue
        ma, mb = sum(la) / len(la), sum(lb) / len(lb)
        sd = math.sqrt(sum((x - ma) ** 2 for x in la) / max(len(la) - 1, 1)) / math.sqrt(len(la))
        z = abs(mb - ma) / sd if sd > 0 else float("inf")
        worst = max(worst, z)
        print(f"| {lo + 1}-{lo + args.bin} | {ma:.4f} | {mb:.4f} | {100 * (mb - ma) / ma:+.1f}% | {sd:.4f} | {z:.1f} |")
    va = {r["step"]: r for r in ra if any(k.startswith("val/") for k in r)}
    vb = {r["step"]: r for r in rb if any(k.startswith("val/") for k in r)}
    keys = sorted({k for r in va.values() for k in r if k.startswith("val/")})
    if set(va) & set(vb):
        print("\n| step | " + " | ".join(f"{k} A / B" for k in keys) + " |")
        print("|---|" + "---|" * len(keys))
        for step in sorted(set(va) & set(vb)):
            cells = [f"{va[step].get(k, float('nan')):.3f} / {vb[step].get(k, float('nan')):.3f}" for k in keys]
            print(f"| {step} | " + " | ".join(cells) + " |")
    for name, rows in (("A", ra), ("B", rb)):
        timed = [r for r in rows if "seconds" in r]
        if len(timed) >= 2:
            rate = (timed[-1]["seconds"] - timed[0]["seconds"]) / (timed[-1]["step"] - timed[0]["step"])
            print(f"{name}: {rate:.3f} s/step over steps {timed[0]['step']}-{timed[-1]['step']}")
    print(f"largest |B - A| over its bin noise: {worst:.1f}")


if __name__ == "__main__":
    main()
