"""Training compositions over a demonstration store, as a torch ``Dataset`` of keypose rows.

``KeyposeDataset(path, composition="95_5")`` takes, for every task family, the first 95 base-role and
the first 5 role-reversed episodes of the store (commit order, i.e. seed order), so compositions are
nested: the 5 reversed episodes of 95:5 are among the 50 of 50:50. Any ``"A_B"`` works for an
imbalance sweep beyond the paper.

Options (the data-level baselines):

* ``augment="arm_swap"`` — the paper's arm-swap augmentation, applied with probability 0.5;
* ``augment="mirror"`` — the exact mirror augmentation (``biroad.data.augment.mirror``), p = 0.5;
* ``oversample=True`` — the paper's minority oversampling: within each task the rows of the smaller
  configuration are repeated (in a seeded order) until both configurations are equally frequent.

``action_horizon=K`` serves ``action`` as ``(K, 2, 8)``: the row's keypose and the K - 1 after it in the
same episode, the episode's last keypose repeated past its end (chunked policies; K = 1 is the row's own
keypose, ``(1, 2, 8)``).

Augmentation randomness comes from ``(seed, epoch, index)``: the same seed and epoch give the same
samples in any worker; call ``set_epoch`` every epoch. Samples are dicts of numpy arrays (``collate`` turns
a list of them into a batch of tensors; ``iter_batches`` gives a dataset's rows in order, as validation
reads them).
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from biroad.data import augment as A
from biroad.data.store import DemoStore, open_dataset, row_arrays

try:
    from torch.utils.data import Dataset
except ImportError:  # pragma: no cover - torch is a dependency; keep biroad.data importable without it
    Dataset = object  # type: ignore[misc,assignment]

AUGMENTS = (None, "arm_swap", "mirror")


def parse_composition(composition: str) -> tuple[int, int]:
    """``"95_5"`` -> ``(95, 5)`` episodes per family (base, reversed)."""
    m = re.fullmatch(r"(\d+)_(\d+)", str(composition))
    if not m or (int(m[1]) + int(m[2]) == 0):
        raise ValueError(
            f"a composition is 'A_B': A base-role and B role-reversed episodes per task family, such as "
            f"'50_50' or '95_5'; got {composition!r}"
        )
    return int(m[1]), int(m[2])


class KeyposeDataset(Dataset):
    """Keypose rows of a composition of a store; see the module docstring."""

    def __init__(
        self,
        path: str | Path | DemoStore,
        *,
        composition: str = "50_50",
        tasks: list[str] | None = None,
        augment: str | None = None,
        oversample: bool = False,
        seed: int = 0,
        validate: bool = True,
        action_horizon: int = 1,
        mirror_pair: bool = False,
    ) -> None:
        self.mirror_pair = bool(mirror_pair)  # each sample also carries its mirror image (``sample["mirrored"]``)
        if augment not in AUGMENTS:
            raise ValueError(f"augment must be one of {AUGMENTS}, got {augment!r}")
        if isinstance(action_horizon, bool) or not isinstance(action_horizon, int) or action_horizon < 1:
            raise ValueError(f"action_horizon is a number of keyposes, a whole number >= 1, got {action_horizon!r}")
        store = path if isinstance(path, DemoStore) else open_dataset(path, check_values=validate)
        self.store = store
        self.composition = composition
        self.augment = augment
        self.oversample = oversample
        self.seed = seed
        self.action_horizon = action_horizon
        self.epoch = 0
        self.cameras = store.settings.cameras
        self.tasks = list(tasks) if tasks is not None else list(store.tasks)
        unknown = [t for t in self.tasks if t not in store.tasks]
        if unknown:
            raise ValueError(f"tasks {unknown} are not in {store.path} (it holds {list(store.tasks)})")
        n_base, n_rev = parse_composition(composition)

        # select the first n episodes of each (task, configuration) pool
        rows: list[np.ndarray] = []
        ahead: list[np.ndarray] = []  # per loaded row, the positions of its next K keyposes among the loaded rows
        self.counts: dict[str, dict[str, int]] = {}
        for task in self.tasks:
            for cfg, want in ((0, n_base), (1, n_rev)):
                table = store.episodes(task, cfg)
                if len(table) < want:
                    raise ValueError(
                        f"composition {composition} needs {want} {('base', 'reversed')[cfg]} episodes of {task}, "
                        f"but {store.path} holds {len(table)}; collect more (biroad collect --train-episodes)"
                    )
                chosen = table[:want]
                self.counts[f"{task}/{('base', 'reversed')[cfg]}"] = {
                    "episodes": int(want),
                    "rows": int(chosen[:, 4].sum()),
                }
                for _, _, _, start, n in chosen:
                    first = sum(len(r) for r in rows)
                    rows.append(np.arange(start, start + n))
                    steps = np.minimum(np.arange(n)[:, None] + np.arange(action_horizon), n - 1)  # (n, K)
                    ahead.append(first + steps)
        self.rows = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
        self._ahead = np.concatenate(ahead) if ahead else np.zeros((0, action_horizon), dtype=np.int64)
        # one bulk read of the selected rows, kept in memory (fast random access for the DataLoader)
        self._data = {key: store.read(key, self.rows) for key in row_arrays(store.settings)}
        self.index = self._build_index()

    def _build_index(self) -> np.ndarray:
        """Positions into the loaded rows, one per sample of an epoch."""
        base = np.arange(len(self.rows))
        if not self.oversample:
            return base
        rng = np.random.default_rng([self.seed, 7])
        out = []
        task_ids = self._data["task_id"]
        cfgs = self._data["role_config"]
        for task in self.tasks:
            t = self.store.tasks.index(task)
            groups = [base[(task_ids == t) & (cfgs == c)] for c in (0, 1)]
            target = max(len(g) for g in groups)
            for g in groups:
                if len(g) == 0:
                    continue
                reps = int(np.ceil(target / len(g)))
                tiled = np.concatenate([rng.permutation(g) for _ in range(reps)])[:target]
                out.append(np.sort(tiled) if len(g) == target else tiled)
        return np.concatenate(out)

    def set_epoch(self, epoch: int) -> None:
        """Make the augmentation draws of this epoch (call before each epoch)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, Any]:
        j = int(self.index[i])
        sample = {key: value[j] for key, value in self._data.items()}
        if self.action_horizon > 1:
            sample["action"] = self._data["action"][self._ahead[j], 0]  # (K, 2, 8)
        sample["depth"] = sample["depth"].astype(np.float32)
        if self.augment is not None:
            coin = np.random.default_rng([self.seed, self.epoch, i]).random() < 0.5
            if coin:
                fn = A.swap_arms if self.augment == "arm_swap" else A.mirror
                sample = fn(sample, self.cameras)
        if self.mirror_pair:  # the observation and target reflected about y = 0 (a mirror-consistency loss)
            m = A.mirror(sample, self.cameras)
            sample["mirrored"] = {k: m[k] for k in ("rgb", "depth", "intrinsics", "extrinsics", "proprio", "action")}
        return sample

    def summary(self) -> dict[str, Any]:
        """Episodes and rows selected per task and configuration, and the epoch length."""
        return {
            "composition": self.composition,
            "per_task": self.counts,
            "episodes": sum(v["episodes"] for v in self.counts.values()),
            "rows": len(self.rows),
            "samples_per_epoch": len(self),
            "augment": self.augment,
            "oversample": self.oversample,
            "action_horizon": self.action_horizon,
        }

    def __repr__(self) -> str:
        s = self.summary()
        return (
            f"KeyposeDataset({self.store.path}, composition={self.composition!r}: {s['episodes']} episodes, "
            f"{s['rows']} rows, {s['samples_per_epoch']} samples per epoch)"
        )

    def instructions(self) -> dict[str, str]:
        """The instruction of each task of the store, by task name."""
        return dict(self.store.attrs.get("instructions", {}))

    def instructions_by_task_id(self) -> list[str]:
        """The instruction of each of the store's tasks, indexed by a row's ``task_id``."""
        of_task = self.instructions()
        return [of_task[t] for t in self.store.tasks]

    def normalizer_stats(self) -> dict[str, Any]:
        """Bounds ``pos_min``, ``pos_max`` (3,) of every position in the rows (actions and proprioception), the
        statistics a policy's ``fit_normalizer`` takes (torch tensors)."""
        import torch

        pos = np.concatenate(
            [self._data["action"][..., :3].reshape(-1, 3), self._data["proprio"][..., :3].reshape(-1, 3)]
        )
        return {"pos_min": torch.from_numpy(pos.min(0)), "pos_max": torch.from_numpy(pos.max(0))}

    @classmethod
    def whole_store(cls, store: DemoStore, tasks: list[str], *, action_horizon: int = 1) -> KeyposeDataset:
        """Every episode ``store`` holds for ``tasks`` (the smallest per-task pool sets the count per
        configuration): a validation or diagnostic set."""
        counts = [min(len(store.episodes(t, c)) for t in tasks) for c in (0, 1)]
        if min(counts) == 0:
            raise ValueError(f"{store.path} has no episodes of some task and configuration among {tasks}")
        return cls(
            store, composition=f"{counts[0]}_{counts[1]}", tasks=tasks, validate=False, action_horizon=action_horizon
        )


def collate(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """A list of samples -> a batch of tensors with a leading batch axis."""
    from torch.utils.data import default_collate

    return default_collate(samples)


def to_device(batch: Mapping[str, Any], device: Any, instructions: list[str]) -> dict[str, Any]:
    """A collated batch on ``device``, with each row's instruction (``instructions`` by task id) under
    ``"instruction"``: what a policy reads."""
    import torch

    out = {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}
    if isinstance(batch.get("mirrored"), Mapping):  # the mirrored sample's arrays, on the device too
        out["mirrored"] = {k: v.to(device, non_blocking=True) for k, v in batch["mirrored"].items()}
    out["instruction"] = [instructions[int(t)] for t in batch["task_id"]]
    return out


def iter_batches(dataset: KeyposeDataset, batch_size: int, device: Any) -> Iterator[dict[str, Any]]:
    """Every row of ``dataset`` in order, in batches on ``device`` with each row's instruction (validation and
    offline errors)."""
    from torch.utils.data import DataLoader

    instructions = dataset.instructions_by_task_id()
    for batch in DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=collate):
        yield to_device(batch, device, instructions)
