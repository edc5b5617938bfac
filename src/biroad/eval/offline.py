"""Offline keypose errors of a policy on a demonstration store: the training loop's validation metrics, and
the errors per task, configuration and keypose index.

``offline_metrics`` is what validation logs (the loss and the position accuracy within 1 cm, 3DFA's rule for
the best checkpoint). It averages over every arm and every keypose, which hides where a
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

__all__ = ["KeyposeErrors", "action_errors", "keypose_error_table", "keypose_errors", "offline_metrics"]


def action_errors(pred: Any, gt: Any) -> tuple[Any, Any, Any]:
    """Keyposes ``(B, 2, 8)`` against the demonstrated ones: position error (m), rotation error (degrees)
    and whether the gripper state is right, each ``(B, 2)`` (torch tensors)."""
    import torch

    pred, gt = pred.float(), gt.float()
    pos = (pred[..., :3] - gt[..., :3]).norm(dim=-1)
    dot = (pred[..., 3:7] * gt[..., 3:7]).sum(-1).abs().clamp(max=1.0)
    return pos, (2 * torch.acos(dot)).rad2deg(), (pred[..., 7] > 0.5) == (gt[..., 7] > 0.5)


def offline_metrics(policy: Any, dataset: Any, *, batch_size: int, device: Any, seed: int = 0) -> dict[str, float]:
    """Loss and next-keypose accuracy of ``policy`` on every row of ``dataset`` (a ``KeyposeDataset``): the
    position within 1 cm (both arms counted), the mean errors and the gripper states. The draws of the loss and
    of the prediction come from one generator seeded with ``seed``."""
    import torch

    from biroad.data import iter_batches

    was_training = policy.training
    policy.eval()
    gen = torch.Generator(device=device).manual_seed(seed)
    losses, hits, pos_err, rot_err, grip_ok, n = [], 0.0, 0.0, 0.0, 0.0, 0
    try:
        with torch.no_grad():
            for b in iter_batches(dataset, batch_size, device):
                b["generator"] = gen
                loss, _, pred = policy.loss_and_predict(b, generator=gen)
                losses.append(float(loss) * len(b["task_id"]))
                d, rot, grip = action_errors(pred[:, 0], b["action"][:, 0])
                hits += float((d < 0.01).float().sum())
                pos_err += float(d.sum())
                rot_err += float(rot.sum())
                grip_ok += float(grip.float().sum())
                n += d.numel()
    finally:
        policy.train(was_training)
    rows = n // 2
    return {
        "val/loss": sum(losses) / max(rows, 1),
        "val/pos_acc_1cm": hits / max(n, 1),
        "val/pos_err_cm": 100 * pos_err / max(n, 1),
        "val/rot_err_deg": rot_err / max(n, 1),
        "val/gripper_acc": grip_ok / max(n, 1),
    }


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

    from biroad.data import KeyposeDataset, iter_batches, open_dataset

    st = store if hasattr(store, "episodes") else open_dataset(store)
    tasks = list(tasks) if tasks is not None else list(st.tasks)
    missing = [t for t in tasks if t not in st.tasks]
    if missing:
        raise ValueError(f"tasks {missing} are not in {st.path} (it holds {list(st.tasks)})")
    data = KeyposeDataset.whole_store(st, tasks)
    first = next(iter(policy.parameters()), None)
    dev = first.device if first is not None else torch.device("cpu")
    gen = torch.Generator(device=dev).manual_seed(seed)
    was_training = policy.training
    policy.eval()
    groups: dict[tuple[int, int, int], list[tuple[float, float, bool, bool]]] = defaultdict(list)
    try:
        with torch.no_grad():
            for b in iter_batches(data, batch_size, dev):
                pred = policy.predict(b, generator=gen)[:, 0]  # the next keypose
                pos, rot, grip = (x.cpu() for x in action_errors(pred, b["action"][:, 0]))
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
