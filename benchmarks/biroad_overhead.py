"""How much does BiRoAD cost? Prints figures measured in one run (ratios, so a noisy machine is fine).

1. Forward + backward time of ``BiRoAD(C)`` relative to one transformer layer of the same width C:
   * "3DFA head": BiRoAD on the 2 trajectory tokens (one per arm) of each sample, the way the flow
     actor uses it, against one self-attention layer over [trajectory ‖ sampled scene tokens];
   * "same tokens": both on the same number of arm tokens (an upper bound on the relative cost).
2. Speed-up of the fused antisymmetric branch (one first-layer product) over the two-call form
   ``phi_A(d) - phi_A(-d)`` of the paper's release, forward + backward of the whole module.

Usage: ``python benchmarks/biroad_overhead.py [--threads 1] [--rounds 7]``
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from torch import nn

from biroad.nn import BiRoAD


def fwd_bwd(module: nn.Module, x: torch.Tensor) -> Callable[[], None]:
    def run() -> None:
        module.zero_grad(set_to_none=True)
        module(x).sum().backward()

    return run


def time_interleaved(fns: dict[str, Callable[[], None]], rounds: int, min_time: float = 0.2) -> dict[str, float]:
    """Median seconds per call of each function, measured in alternating rounds."""
    for fn in fns.values():  # warm-up
        for _ in range(3):
            fn()
    per_call: dict[str, list[float]] = {k: [] for k in fns}
    # calls per round so that each round takes about ``min_time``
    reps = {}
    for k, fn in fns.items():
        t0 = time.perf_counter()
        fn()
        reps[k] = max(1, int(min_time / max(time.perf_counter() - t0, 1e-6)))
    for _ in range(rounds):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(reps[k]):
                fn()
            per_call[k].append((time.perf_counter() - t0) / reps[k])
    return {k: statistics.median(v) for k, v in per_call.items()}


def transformer_layer(width: int, heads: int, ff: int) -> nn.Module:
    # post-norm, as the 3DFA attention layers (pre_norm=False); dropout off for timing
    return nn.TransformerEncoderLayer(width, heads, dim_feedforward=ff, dropout=0.0, batch_first=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    parser.add_argument("--rounds", type=int, default=7, help="interleaved timing rounds")
    parser.add_argument("--width", type=int, default=120, help="feature width C (3DFA: 120)")
    parser.add_argument("--batch", type=int, default=64, help="batch size")
    parser.add_argument("--scene-tokens", type=int, default=150, help="sampled scene tokens in self-attn")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    c, b = args.width, args.batch
    print(f"torch {torch.__version__}, {args.threads} thread(s), width C={c}, batch {b}")

    # 1a. the flow actor's use: 2 arm tokens per sample vs a layer over 2 + scene tokens
    biroad = BiRoAD(c)
    layer = transformer_layer(c, 8, c)
    x_pair = torch.randn(b, 1, 2, c, requires_grad=True)  # (B, T=1, arms, C)
    x_seq = torch.randn(b, 2 + args.scene_tokens, c, requires_grad=True)  # (B, tokens, C)
    t = time_interleaved({"biroad": fwd_bwd(biroad, x_pair), "layer": fwd_bwd(layer, x_seq)}, args.rounds)
    print("\n1. forward+backward time, BiRoAD vs one transformer layer (8 heads, FF width C)")
    print(f"{'setting':<44}{'BiRoAD ms':>11}{'layer ms':>10}{'ratio':>8}")
    print(
        f"{f'3DFA head: 2 arm tokens vs {2 + args.scene_tokens} tokens':<44}"
        f"{1e3 * t['biroad']:>11.3f}{1e3 * t['layer']:>10.3f}{t['biroad'] / t['layer']:>8.3f}"
    )
    # 1b. same number of arm tokens on both sides
    for tokens in (32, 128):
        x_pair = torch.randn(b, tokens // 2, 2, c, requires_grad=True)
        x_seq = torch.randn(b, tokens, c, requires_grad=True)
        t = time_interleaved({"biroad": fwd_bwd(biroad, x_pair), "layer": fwd_bwd(layer, x_seq)}, args.rounds)
        print(
            f"{f'same tokens: {tokens} arm tokens each':<44}"
            f"{1e3 * t['biroad']:>11.3f}{1e3 * t['layer']:>10.3f}{t['biroad'] / t['layer']:>8.3f}"
        )

    # 2. fused odd branch vs two calls
    print("\n2. fused antisymmetric branch vs the two-call form (whole module, forward+backward)")
    print(f"{'width':>6}{'positions':>11}{'fused ms':>10}{'two-call ms':>13}{'speed-up':>10}")
    for width, positions in ((c, b), (c, b * 64), (512, b * 16)):
        fused = BiRoAD(width, fused=True)
        two = BiRoAD(width, fused=False)
        two.load_state_dict(fused.state_dict())
        x = torch.randn(positions, 2, width, requires_grad=True)
        t = time_interleaved({"fused": fwd_bwd(fused, x), "two": fwd_bwd(two, x)}, args.rounds)
        print(
            f"{width:>6}{positions:>11}{1e3 * t['fused']:>10.3f}{1e3 * t['two']:>13.3f}{t['two'] / t['fused']:>9.2f}x"
        )
    n = sum(p.numel() for p in BiRoAD(c).parameters())
    n_layer = sum(p.numel() for p in transformer_layer(c, 8, c).parameters())
    print(f"\nparameters: BiRoAD({c}) {n:,}; transformer layer {n_layer:,} ({n / n_layer:.2f}x)")


if __name__ == "__main__":
    main()
