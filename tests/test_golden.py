"""Golden numbers: a trained ``debug`` model and its evaluation, pinned to the bit.

A refactor of the trainer, the policies, the data pipeline or the evaluator must leave these numbers exactly
as they are: the weights after training (a hash of every tensor's bytes), the logged losses and validation
metrics, the offline keypose errors, the evaluation's episode records and the closed-loop keyposes of two
episodes per configuration (``closed_loop_drift``). This test wrote ``tests/golden/flow_actor_debug.json``
(``BIROAD_WRITE_GOLDEN=1 pytest tests/test_golden.py``); write it anew only for a change that is meant to
move the numbers, and say so in the commit.

Floating-point results are only bit-identical on the same PyTorch build, CPU instruction set and CPU model (two
AVX-512 machines of the same PyTorch build, one an AMD EPYC, trained the same code to other weights: measured), and
with numpy at the same SIMD level (the simulator's episodes). Two AMD EPYC AVX-512 machines of one name (one of CPU
family 26, the other's family not recorded) trained the same weights and played the same episodes, and the
closed-loop drift's distances differed in their last digits (measured): the CPU model is recorded with its family
and model numbers. The file records the platform, and on another platform the test is skipped with the reason (it
cannot tell a refactor's change from the platform's there).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

GOLDEN = Path(__file__).parent / "golden" / "flow_actor_debug.json"


def _platform() -> dict[str, str | None]:
    from biroad._code import platform_info

    info = platform_info()
    return {
        "torch": torch.__version__,
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cpu": info["cpu"],
        "numpy_simd": info["simd"],
    }


def _weights_digest(path: Path) -> str:
    state = load_file(str(path))
    h = hashlib.sha256()
    for name in sorted(state):
        t = state[name].contiguous()
        h.update(name.encode())
        h.update(str(t.dtype).encode() + str(tuple(t.shape)).encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _numbers(tiny_store: Path, tmp: Path) -> dict:
    """Everything the golden file pins, computed afresh."""
    from biroad.data import store_path
    from biroad.eval.drift import closed_loop_drift
    from biroad.eval.offline import keypose_errors
    from biroad.eval.rollout import EvalConfig, evaluate, read_records
    from biroad.train import TrainConfig, load_policy, train
    from biroad.train.checkpoint import resolve_checkpoint

    run = train(
        TrainConfig(
            data=str(store_path(tiny_store, "train")),
            val=str(store_path(tiny_store, "val")),
            out=str(tmp / "run"),
            preset="debug",
            policy_overrides={"biroad": "biroad"},
            composition="3_3",
            steps=4,
            batch_size=4,
            val_every=2,
            ckpt_every=2,
            log_every=1,
            seed=0,
            progress=False,
        )
    )
    ckpt = resolve_checkpoint(run / "last.json")
    metrics = [
        {k: v for k, v in json.loads(line).items() if k != "seconds"}
        for line in (run / "metrics.jsonl").read_text().splitlines()
    ]
    evaluate(EvalConfig(checkpoint=str(run), out=str(tmp / "eval"), episodes=2, max_steps=6, progress=False))
    records = [{k: v for k, v in r.items() if k != "seconds"} for r in read_records(tmp / "eval" / "episodes.jsonl")]
    records.sort(key=lambda r: (r["task"], r["role_config"], r["seed"]))
    policy = load_policy(run).eval()
    offline = [r.to_dict() for r in keypose_errors(policy, store_path(tiny_store, "val"))]
    drift = [
        r.to_dict()
        for rc in ("base", "reversed")
        for r in closed_loop_drift(policy, "handover", rc, episodes=2, max_steps=6)
    ]
    # the rows' pointing fields came after the golden file; the debug preset does not point, so they are None
    pointing = [k for k in drift[0] if k.endswith(("_anchor_cm", "_offset_cm"))]
    assert len(pointing) == 4 and all(r.pop(k) is None for r in drift for k in pointing)
    return {
        "weights_sha256": {"model": _weights_digest(ckpt / "model.safetensors")},
        "best": json.loads((run / "best.json").read_text()),
        "metrics": metrics,
        "eval_records": records,
        "keypose_errors": offline,
        "closed_loop_drift": drift,
    }


def _normalise(x):
    """JSON round trip (tuples become lists, floats keep every bit: json writes repr)."""
    return json.loads(json.dumps(x))


@pytest.mark.slow
def test_trained_debug_model_and_its_evaluation_are_bit_identical_to_the_golden_file(tiny_store, tmp_path):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the float sums' order depends on the thread count
    try:
        numbers = _normalise(_numbers(tiny_store, tmp_path))
    finally:
        torch.set_num_threads(threads)
    if os.environ.get("BIROAD_WRITE_GOLDEN"):
        if GOLDEN.exists():
            raise FileExistsError(f"{GOLDEN} exists; move it away first to write it anew")
        GOLDEN.parent.mkdir(parents=True, exist_ok=True)
        GOLDEN.write_text(json.dumps({"platform": _platform(), **numbers}, indent=1) + "\n")
    golden = json.loads(GOLDEN.read_text())
    recorded = golden.pop("platform")
    if recorded != _platform():
        pytest.skip(
            f"the golden numbers were recorded on {recorded}, this is {_platform()}: not comparable bit for bit"
        )
    for key, value in golden.items():
        assert numbers[key] == value, f"{key} moved: a refactor changed the numbers"
    assert set(numbers) == set(golden)
