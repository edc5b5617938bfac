"""Helpers several test modules share (not tests): the paper's tables, synthetic policy batches, scripted
policies. Fixtures live in ``conftest.py``."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import torch

from biroad.eval.results import Results
from biroad.policies import Policy

# -- the paper's 3DFA rows -----------------------------------------------------------------------------

PAPER_TASKS = (
    "handover",
    "lift_laptop",
    "pick_up_plate",
    "put_bottle_in_fridge",
    "put_item_in_drawer",
    "sweep_to_dustpan",
    "take_tray_out_of_oven",
    "take_shoes_out_of_box",
)
# The paper's supplementary per-task table (percent, base / reversed), 3DFA and 3DFA + BiRoAD.
PAPER_PER_TASK = {
    ("3DFA", "95_5"): [(100, 84), (100, 20), (64, 44), (80, 22), (90, 24), (50, 74), (88, 90), (78, 42)],
    ("3DFA + BiRoAD", "95_5"): [
        (96, 86),
        (96, 78),
        (72, 66),
        (92, 22),
        (94, 42),
        (86, 32),
        (94, 86),
        (94, 94),
    ],
    ("3DFA", "50_50"): [(86, 94), (78, 14), (64, 74), (88, 8), (82, 96), (46, 68), (74, 86), (78, 100)],
    ("3DFA + BiRoAD", "50_50"): [
        (92, 98),
        (76, 92),
        (84, 82),
        (92, 46),
        (90, 96),
        (50, 52),
        (80, 76),
        (100, 60),
    ],
}
# The paper's main table: Config.-level avg (base, rev), Mean, HM, Worst, Gap.
PAPER_ROWS = {
    ("3DFA", "95_5"): (81.25, 50.00, 65.62, 56.56, 46.75, 37.75),
    ("3DFA + BiRoAD", "95_5"): (90.50, 63.25, 76.88, 71.21, 63.25, 27.25),
    ("3DFA", "50_50"): (74.50, 67.50, 71.00, 63.42, 56.50, 29.00),
    ("3DFA + BiRoAD", "50_50"): (83.00, 75.25, 79.12, 77.41, 71.50, 15.25),
}


def paper_results(*, outcomes: bool = False) -> Results:
    """The paper's 3DFA rows; with ``outcomes``, as 50 episodes per configuration."""
    res = Results()
    for (method, comp), rows in PAPER_PER_TASK.items():
        for task, (b, r) in zip(PAPER_TASKS, rows, strict=True):
            for cfg, rate in (("base", b), ("reversed", r)):
                if outcomes:
                    k = rate // 2
                    eps = [{"seed": 10_000 + i, "success": i < k} for i in range(50)]
                    res.add(method, comp, task, cfg, episodes=eps)
                else:
                    res.add(method, comp, task, cfg, success_rate=rate)
    return res


# -- policies ------------------------------------------------------------------------------------------

INSTRUCTIONS = ("hand the item over to the other arm", "pick up the plate")


def synthetic_batch(policy, b: int = 2, seed: int = 0) -> dict:
    """A batch of ``b`` random observations of the policy's cameras, size and history, and its targets."""
    g = torch.Generator().manual_seed(seed)
    cfg = policy.config
    n, h = len(cfg.cameras), cfg.image_size
    k = torch.tensor([[h, 0, (h - 1) / 2], [0, h, (h - 1) / 2], [0, 0, 1.0]])
    e = torch.eye(4)
    e[:3, 3] = torch.tensor([1.5, 0.0, 1.5])
    e[:3, :3] = torch.tensor([[0.0, 0, -1], [1, 0, 0], [0, -1, 0]])  # looking along -x
    quat = torch.nn.functional.normalize(torch.randn(b, 2, 4, generator=g), dim=-1)
    pose = torch.cat(
        [
            torch.rand(b, 2, 3, generator=g) * 0.4 + torch.tensor([0.3, -0.2, 0.8]),
            quat,
            (torch.rand(b, 2, 1, generator=g) > 0.5).float(),
        ],
        dim=-1,
    )
    return {
        "rgb": torch.randint(0, 255, (b, n, 3, h, h), generator=g, dtype=torch.uint8),
        "depth": 1.0 + torch.rand(b, n, h, h, generator=g),
        "intrinsics": k.expand(b, n, 3, 3).clone(),
        "extrinsics": e.expand(b, n, 4, 4).clone(),
        "proprio": pose[:, None].expand(b, cfg.nhist, 2, 8).clone(),
        "action": pose[:, None].expand(b, policy.action_horizon, 2, 8).clone(),
        "instruction": [INSTRUCTIONS[i % 2] for i in range(b)],
    }


def fitted(policy):
    """The policy with its workspace normaliser set to a box around ``synthetic_batch``'s positions."""
    policy.fit_normalizer({"pos_min": torch.tensor([0.2, -0.5, 0.75]), "pos_max": torch.tensor([0.8, 0.5, 1.3])})
    return policy


class ScriptedPolicy(Policy):
    """A policy without weights whose keyposes a test scripts in ``predict`` (the contract's training half is
    not used): it reads the front camera at 32 x 32 and three keyposes of history."""

    def __init__(self) -> None:
        super().__init__(SimpleNamespace(cameras=("front",), image_size=32, nhist=3))

    def compute_loss(self, batch: Any) -> Any:
        raise NotImplementedError("a scripted policy is not trained")

    def fit_normalizer(self, stats: Any) -> None:
        pass
