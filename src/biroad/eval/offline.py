"""Offline keypose errors of a policy on a demonstration store, per task, configuration and keypose index.

The training loop's validation metric averages over every arm and every keypose, which hides where a
policy goes wrong: an idle arm's keypose and one that follows from the previous pose are easy, the first
approach of an arm (which has to be read from the scene) is not. ``keypose_errors`` splits the errors by
the keypose's index in its episode so such a keypose stands out::

    rows = keypose_errors(load_policy("runs/x"), "data/val.zarr")
    print(keypose_error_table(rows))
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from biroad.roles import ROLE_CONFIGS

__all__ = ["KeyposeErrors", "keypose_error_table", "keypose_errors"]


@dataclass(frozen=True)
class KeyposeErrors:
    """The errors of one keypose index of one task and configuration, over the store's episodes."""

    task: str
    role_config: str  # "base" | "reversed"
    keypose: int  # index of the keypose in its episode (0: chosen from the first observation)
    count: int  # episodes that have this keypose
    median_pos_cm: float  # median over episodes of the worse arm's position error
    within_2cm: float  # fraction with both arms within 2 cm and the right gripper state
    median_rot_deg: float  # median over episodes of the worse arm's rotation error
    gripper_acc: float  # fraction with both grippers right

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def keypose_errors(
    policy: Any,
    store: str | Path | Any,
    *,
    tasks: list[str] | None = None,
    batch_size: int = 64,
    seed: int = 0,
) -> list[KeyposeErrors]:
    """Predict every row of ``store`` (a path or an open store) with ``policy``; errors per keypose index.

    Every episode of the store counts (for the given tasks, default all). The flow's noise comes from a
    generator seeded with ``seed``, so the same policy and store give the same rows. Batches go to the
    device of the policy's parameters.
    """
    import torch

    from biroad.data import open_dataset
    from biroad.train.trainer import action_errors, instructions_by_task_id, ordered_batches, whole_store_dataset

    st = store if hasattr(store, "episodes") else open_dataset(store)
    tasks = list(tasks) if tasks is not None else list(st.tasks)
    missing = [t for t in tasks if t not in st.tasks]
    if missing:
        raise ValueError(f"tasks {missing} are not in {st.path} (it holds {list(st.tasks)})")
    data = whole_store_dataset(st, tasks)
    instructions = instructions_by_task_id(data)
    first = next(iter(policy.parameters()), None)
    dev = first.device if first is not None else torch.device("cpu")
    gen = torch.Generator(device=dev).manual_seed(seed)
    was_training = policy.training
    policy.eval()
    groups: dict[tuple[int, int, int], list[tuple[float, float, bool, bool]]] = defaultdict(list)
    try:
        with torch.no_grad():
            for b in ordered_batches(data, batch_size, dev, instructions):
                pos, rot, grip = (x.cpu() for x in action_errors(policy.predict(b, generator=gen), b["action"][:, -1]))
                grip = grip.all(-1)
                ok = (pos < 0.02).all(-1) & grip
                keys = zip(*(b[k].tolist() for k in ("task_id", "role_config", "step")), strict=True)
                for i, key in enumerate(keys):
                    groups[key].append((float(pos[i].max()), float(rot[i].max()), bool(ok[i]), bool(grip[i])))
    finally:
        policy.train(was_training)
    rows = []
    for (task_id, rc, k), vals in sorted(groups.items()):
        arr = np.asarray(vals, dtype=np.float64)
        rows.append(
            KeyposeErrors(
                task=st.tasks[task_id],
                role_config=ROLE_CONFIGS[rc],
                keypose=k,
                count=len(vals),
                median_pos_cm=float(np.median(arr[:, 0]) * 100),
                within_2cm=float(arr[:, 2].mean()),
                median_rot_deg=float(np.median(arr[:, 1])),
                gripper_acc=float(arr[:, 3].mean()),
            )
        )
    return rows


def keypose_error_table(rows: list[KeyposeErrors]) -> str:
    """A Markdown table: one line per task and configuration, one ``cm / degrees (within 2 cm)`` cell per
    keypose. The rotation is there because a keypose can be right in position and wrong by a half turn (a
    gripper turned 180 degrees about its axis), which positions alone never show."""
    by_key: dict[tuple[str, str], dict[int, KeyposeErrors]] = defaultdict(dict)
    for r in rows:
        by_key[(r.task, r.role_config)][r.keypose] = r
    width = max((r.keypose for r in rows), default=-1) + 1
    head = "| task | config | " + " | ".join(f"k{k}" for k in range(width)) + " |"
    lines = [head, "|---|---|" + "---|" * width]
    for (task, rc), ks in by_key.items():
        cells = [
            f"{ks[k].median_pos_cm:.1f} / {ks[k].median_rot_deg:.0f}° ({ks[k].within_2cm:.2f})" if k in ks else ""
            for k in range(width)
        ]
        lines.append(f"| {task} | {rc} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        "cells: median worse-arm position error, cm / median worse-arm rotation error, degrees "
        "(fraction: both arms within 2 cm, right gripper)"
    )
    return "\n".join(lines)
