"""What BiRoAD costs inside a policy (the flow actor, or the π0-style VLA): base vs + BiRoAD, in one run.

Prints, for the chosen presets (default: the flow actor's ``cpu`` and ``paper``, π0's ``cpu``: its paper size
needs an accelerator; synthetic batches of the real shapes, 3 cameras at 128 x 128):
  * training steps per second (forward, backward, AdamW step; interleaved rounds, medians) and the
    ratio + BiRoAD / base;
  * peak memory of training (each variant in fresh subprocesses: the peak RSS of three training steps
    minus that of the same process without them);
  * inference milliseconds per keypose (batch 1, the preset's flow steps);
  * BiRoAD's share of the parameters;
  * validation's cost per row, the loss and the prediction from one encoding against two (cpu preset);
  * the noise-free accounting of one training step: matmul FLOPs (forward + backward, from
    ``torch.utils.flop_counter``) with BiRoAD's own share, and the bytes a step holds: activations saved
    for backward plus 16 B per parameter (fp32 weights, gradients and AdamW's two moments);
and, with ``--episodes``, evaluation episodes per minute in the simulator (one worker, cpu preset).

``--trainer`` instead times the trainer's step before and after its speed-ups, in one run (the flow actor +
BiRoAD, ``cpu``, interleaved rounds): *before* is AdamW's loop over parameters, the rotary encoding's broadcast
angles and strided halves, the scene's farthest-point sampling every step; *after* is the trainer as it is (the
fused AdamW kernel, the angles as one matrix product and contiguous halves, the samples kept per observation:
the batch repeats, as every row does each epoch).

Usage: ``python benchmarks/policy_cost.py [--policy flow_actor|pi0] [--presets cpu paper] [--threads 2]
[--batch 16] [--episodes 0] [--count-only] [--trainer]``
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

import torch

from biroad.policies import make_policy

INSTRUCTIONS = ("hand the item over to the other arm", "pick up the plate", "open the drawer and put the item inside")


def batch_for(policy, b: int) -> dict:
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
    from tests.helpers import synthetic_batch

    out = synthetic_batch(policy, b)
    out["instruction"] = [INSTRUCTIONS[i % 3] for i in range(b)]
    return out


def build(name: str, preset: str, biroad: bool):
    p = make_policy(name, preset, instructions=INSTRUCTIONS, biroad="biroad" if biroad else None)
    p.fit_normalizer({"pos_min": torch.tensor([0.2, -0.5, 0.75]), "pos_max": torch.tensor([0.8, 0.5, 1.3])})
    return p


def step_fn(policy, batch):
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)

    def step() -> None:
        loss, _ = policy.compute_loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return step


def interleaved_medians(steps: dict, rounds: int) -> dict:
    """Median seconds of each variant's step over ``rounds`` rounds that run every variant once, in turn."""
    times: dict = {v: [] for v in steps}
    for _ in range(rounds):
        for v, s in steps.items():
            t0 = time.perf_counter()
            s()
            times[v].append(time.perf_counter() - t0)
    return {v: statistics.median(x) for v, x in times.items()}


def _before_rotary(policy) -> None:
    """The rotary encoding as it was before the speed-up (the same numbers, slower), on this policy only."""
    import types

    from biroad.policies.common.attention import Rotary3D

    def angles(self, pos):
        a = (pos[:, :, None, :, None] * self.freqs[None, None, :, None, :]).flatten(-2)
        return a.cos(), a.sin()

    def rotate(self, x, cos, sin):
        h = self.rotated // 2
        x1, x2, rest = x[..., :h], x[..., h : self.rotated], x[..., self.rotated :]
        return torch.cat([x1 * cos - x2 * sin, x1 * sin + x2 * cos, rest], dim=-1)

    for m in policy.modules():
        if isinstance(m, Rotary3D):
            m.angles, m.rotate = types.MethodType(angles, m), types.MethodType(rotate, m)


def trainer_speed(args) -> None:
    """The trainer's step before and after its speed-ups (module docstring), interleaved, medians."""
    from biroad.policies.common.geometry import PerObservationCache

    batch = None
    steps = {}
    for variant in ("before", "after"):
        torch.manual_seed(0)
        policy = build("flow_actor", "cpu", True).train()
        batch = batch if batch is not None else batch_for(policy, args.batch)
        fused = variant == "after"
        if not fused:
            _before_rotary(policy)
            policy._fps_cache = PerObservationCache(0)
        opt = torch.optim.AdamW(policy.parameters(), lr=1e-4, fused=fused)

        def step(policy=policy, opt=opt, batch=batch) -> None:
            loss, _ = policy.compute_loss(batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        steps[variant] = step
        step(), step()  # warm-up
    t = interleaved_medians(steps, args.rounds)
    print(f"\nthe trainer's step, flow actor + BiRoAD, cpu preset, batch {args.batch}, {args.threads} thread(s):")
    print("| trainer | s/step (median) | steps/s | vs before |")
    print("|---|---|---|---|")
    for v, m in t.items():
        print(f"| {v} | {m:.3f} | {1 / m:.2f} | {t['before'] / m:.2f}x |")


def step_accounting(policy, batch) -> dict:
    """FLOPs and held bytes of one forward + backward, counted rather than timed (the same on any machine)."""
    from torch.utils._python_dispatch import TorchDispatchMode
    from torch.utils.flop_counter import FlopCounterMode

    params = {p.untyped_storage().data_ptr() for p in policy.parameters()}
    saved: dict[int, int] = {}

    def pack(t: torch.Tensor) -> torch.Tensor:
        ptr = t.untyped_storage().data_ptr()
        if ptr not in params:  # weights saved for backward are not activations; views share one storage
            saved[ptr] = t.untyped_storage().nbytes()
        return t

    class OpCounter(TorchDispatchMode):  # each aten op that is not a view is about one kernel launch on a GPU
        ops = 0

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            self.ops += not func.is_view
            return func(*args, **(kwargs or {}))

    counter, ops = FlopCounterMode(display=False), OpCounter()
    with counter, ops, torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        loss, _ = policy.compute_loss(batch)
        loss.backward()
    policy.zero_grad(set_to_none=True)
    n = sum(p.numel() for p in policy.parameters())
    # modules are named by class when the top module's forward is not the entry point
    biroad = sum(sum(c.values()) for k, c in counter.get_flop_counts().items() if k in ("BiRoAD", "PairedMLP"))
    held = sum(saved.values()) + 16 * n
    return {"flops": counter.get_total_flops(), "biroad_flops": biroad, "held": held, "ops": ops.ops}


def memory_child(name: str, preset: str, biroad: bool, b: int, threads: int, steps: int) -> None:
    """Peak resident memory (kB) of a process that builds the policy and a batch, then trains ``steps``."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    policy = build(name, preset, biroad)
    batch = batch_for(policy, b)
    step = step_fn(policy, batch)
    for _ in range(steps):
        step()
    print(json.dumps({"peak_kb": peak_rss_kb()}))


def peak_rss_kb() -> int:
    """This process's peak resident set. Linux's ``VmHWM`` starts afresh at ``exec``; ``ru_maxrss`` would
    carry over the high-water mark of the (large) parent that forked this process."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def peak_mb(args, preset: str, biroad: bool, steps: int) -> float:
    """Peak RSS (MB) of a fresh process that builds the policy and batch and trains ``steps`` steps."""
    cmd = [sys.executable, __file__, "--batch", str(args.batch), "--threads", str(args.threads)]
    cmd += ["--memory-child", args.policy, preset, "1" if biroad else "0", str(steps)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])["peak_kb"] / 1024


def validation_speed(built_preset, rounds: int) -> None:
    """Validation needs a batch's loss and its predicted keyposes: ``compute_loss`` then ``predict`` encode the
    observation twice, ``loss_and_predict`` once (the same numbers, a test checks)."""
    pols, batch = built_preset
    p = pols[False].eval()
    b = len(batch["instruction"])

    def two() -> None:
        with torch.no_grad():
            p.compute_loss(batch)
            p.predict(batch)

    def one() -> None:
        p.loss_and_predict(batch)

    times: dict[str, list[float]] = {"two": [], "one": []}
    two(), one()  # warm-up
    for _ in range(rounds):
        for name, fn in (("two", two), ("one", one)):
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    t = {k: statistics.median(v) for k, v in times.items()}
    print(
        f"\nvalidation (cpu preset, batch {b}): compute_loss + predict {1e3 * t['two'] / b:.1f} ms per row, "
        f"loss_and_predict {1e3 * t['one'] / b:.1f} ms per row, ratio {t['one'] / t['two']:.3f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", default="flow_actor", choices=("flow_actor", "pi0"))
    parser.add_argument("--presets", nargs="+", default=None, help="default: cpu paper (flow_actor), cpu (pi0)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch", type=int, default=16, help="training batch (the paper's global batch is 256)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=0, help="also time this many simulator episodes")
    parser.add_argument("--count-only", action="store_true", help="only the counted table (no timing: busy machines)")
    parser.add_argument("--trainer", action="store_true", help="only the trainer's step before/after its speed-ups")
    parser.add_argument("--memory-child", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.trainer:
        torch.set_num_threads(args.threads)
        trainer_speed(args)
        return
    if args.memory_child:
        name, preset, biroad, steps = args.memory_child
        memory_child(name, preset, biroad == "1", args.batch, args.threads, int(steps))
        return
    presets = args.presets or (["cpu", "paper"] if args.policy == "flow_actor" else ["cpu"])
    torch.set_num_threads(args.threads)
    print(
        f"{args.policy}: torch {torch.__version__}, {args.threads} thread(s), batch {args.batch}, 3 cameras at 128x128"
    )
    built = {}
    for preset in presets:
        torch.manual_seed(0)
        pols = {v: build(args.policy, preset, v).train() for v in (False, True)}
        built[preset] = pols, batch_for(pols[False], args.batch)
    print(f"\ncounted, not timed (one training step, batch {args.batch}):")
    print(
        "| preset | params base | BiRoAD share | GFLOP base | + BiRoAD | FLOP ratio | BiRoAD's own FLOPs "
        "| held MB base | + BiRoAD | held ratio | aten ops base | + BiRoAD |"
    )
    print("|" + "---|" * 12)
    for preset, (pols, batch) in built.items():
        n = {v: sum(x.numel() for x in p.parameters()) for v, p in pols.items()}
        a = {v: step_accounting(p, batch) for v, p in pols.items()}
        print(
            f"| {preset} | {n[False]:,} | {100 * (n[True] - n[False]) / n[True]:.2f}% | {a[False]['flops'] / 1e9:.2f} "
            f"| {a[True]['flops'] / 1e9:.2f} | {a[True]['flops'] / a[False]['flops']:.4f} "
            f"| {100 * a[True]['biroad_flops'] / a[True]['flops']:.3f}% | {a[False]['held'] / 2**20:.0f} "
            f"| {a[True]['held'] / 2**20:.0f} | {a[True]['held'] / a[False]['held']:.4f} "
            f"| {a[False]['ops']:,} | {a[True]['ops']:,} |"
        )
    if args.count_only:
        return
    print("\ntimed:")
    print(
        "| preset | train it/s base | + BiRoAD | time ratio | peak MB base | + BiRoAD | memory ratio "
        "| infer ms/keypose base | + BiRoAD |"
    )
    print("|" + "---|" * 9)
    for preset, (pols, batch) in built.items():
        steps = {v: step_fn(p, batch) for v, p in pols.items()}
        for s in steps.values():  # warm-up
            s()
        t = interleaved_medians(steps, args.rounds)
        mem = {v: peak_mb(args, preset, v, 3) - peak_mb(args, preset, v, 0) for v in (False, True)}
        infer = {}
        one = {k: v[:1] for k, v in batch.items()}
        for v, p in pols.items():
            p.eval()
            p.predict(one)
            t0 = time.perf_counter()
            for _ in range(5):
                p.predict(one)
            infer[v] = (time.perf_counter() - t0) / 5 * 1e3
        print(
            f"| {preset} | {1 / t[False]:.2f} | {1 / t[True]:.2f} | {t[True] / t[False]:.3f} | {mem[False]:.0f} "
            f"| {mem[True]:.0f} | {mem[True] / max(mem[False], 1e-9):.3f} | {infer[False]:.1f} | {infer[True]:.1f} |"
        )
    if "cpu" in built:
        validation_speed(built["cpu"], args.rounds)
    if args.episodes:
        from biroad.eval.rollout import EpisodeRunner

        torch.set_num_threads(1)  # as an evaluation worker
        runner = EpisodeRunner(build(args.policy, "cpu", True).eval())
        t0 = time.perf_counter()
        steps = 0
        for i in range(args.episodes):
            steps += runner.run("handover", "base", 900_000 + i)["steps"]
        dt = time.perf_counter() - t0
        runner.close()
        print(
            f"evaluation (one worker, untrained cpu-preset policy, handover): {60 * args.episodes / dt:.1f} "
            f"episodes/min, {1e3 * dt / steps:.0f} ms per keypose step (policy + simulator)"
        )


if __name__ == "__main__":
    main()
