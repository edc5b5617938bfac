"""Collecting demonstrations: run the scripted experts, write one store per split.

Parallel (one simulator per worker process), deterministic (the same arrays whatever the number of
workers) and resumable (an interrupted run continues where its last committed episode ended).

**Order.** Each (task, configuration) is a *stream* of episodes. Episodes are committed round-robin:
episode 0 of every stream (tasks in order, base before reversed), then episode 1 of every stream, and
so on. So a store of 50 episodes per stream is a prefix of one of 95, and extending a collection
later gives the same store as collecting everything at once.

**Seeds.** The ``k``-th episode of a stream is the ``k``-th seed of the split's range
(``biroad.data.seeds``) on which the expert succeeds; failed seeds are recorded in the manifest with
their reason and skipped. Results that arrive out of order wait until it is their turn.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from biroad._progress import progress_bar
from biroad.data.seeds import TRAIN, VAL, seed_range
from biroad.data.store import DemoStore, StoreError, StoreSettings, store_path
from biroad.roles import ROLE_CONFIGS
from biroad.sim import constants as C

DEFAULT_TRAIN_EPISODES = 95  # per task and configuration: enough for 50:50 and 95:5
DEFAULT_VAL_EPISODES = 10  # an independent 50:50 validation set (10 + 10 per family)
DEFAULT_NHIST = C.DEFAULT_NHIST  # proprioception history per row (3DFA: 3)
MAX_FAILURE_RATE = 0.5  # stop when a stream's expert fails more often than this (after 20 tries)


@dataclass(frozen=True)
class CollectConfig:
    """A collection run. The same config always gives the same stores."""

    tasks: tuple[str, ...]
    out: Path
    train_episodes: int = DEFAULT_TRAIN_EPISODES  # per task and configuration
    val_episodes: int = DEFAULT_VAL_EPISODES  # per task and configuration
    cameras: tuple[str, ...] = C.DEFAULT_CAMERAS
    image_size: int = C.DEFAULT_IMAGE_SIZE
    nhist: int = DEFAULT_NHIST
    workers: int = 1  # simulator processes (one per core)
    perturb: float = 0.0  # m: recovery demonstrations (``biroad.sim.run_expert``), training split only
    push_scale: float = 0.0  # pushers (closed, empty grippers) displaced by this fraction of ``perturb``
    splits: tuple[str, ...] = (TRAIN, VAL)

    def __post_init__(self) -> None:
        if isinstance(self.nhist, bool) or not isinstance(self.nhist, int) or self.nhist < 1:
            raise ValueError(f"nhist is a number of keyposes and must be an integer >= 1 (e.g. 3), got {self.nhist!r}")
        if not self.perturb >= 0:
            raise ValueError(f"perturb is a noise scale in metres and must be >= 0 (e.g. 0.015), got {self.perturb}")
        if not 0 <= self.push_scale <= 1:
            raise ValueError(
                f"push_scale is a fraction of perturb and must be in [0, 1] (e.g. 0.33), got {self.push_scale}"
            )
        if self.push_scale > 0 and self.perturb == 0:
            raise ValueError("push_scale scales the recovery noise: give perturb too (e.g. --perturb 0.015)")

    def episodes_for(self, split: str) -> int:
        return self.train_episodes if split == TRAIN else self.val_episodes

    def recovery_for(self, split: str) -> tuple[float, float]:
        """``(perturb, push_scale)`` of a split: validation measures the clean keyposes, so only the training
        split is perturbed."""
        return (self.perturb, self.push_scale) if split == TRAIN else (0.0, 0.0)


@dataclass
class CollectReport:
    """What a run did, per split."""

    committed: dict[str, int] = field(default_factory=dict)  # episodes in the store at the end
    new: dict[str, int] = field(default_factory=dict)  # episodes this run added
    failures: dict[str, int] = field(default_factory=dict)  # expert failures this run recorded
    seconds: float = 0.0


# -- the work of one episode (runs in a worker process) ----------------------------------------------

_ENVS: dict[tuple, Any] = {}


def _init_worker() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"


def episode_rows(result: Any, nhist: int) -> dict[str, np.ndarray]:
    """Rows of one expert episode: observation ``k`` with the keypose chosen from it."""
    k = result.steps
    obs = result.observations
    proprio = np.stack([o[C.PROPRIO] for o in obs[: k + 1]])  # (K+1, 2, 8)
    hist = np.stack([proprio[np.clip(np.arange(t - nhist + 1, t + 1), 0, None)] for t in range(k)])
    roles = np.array([0, 1] if result.role_config == C.BASE else [1, 0], dtype=np.int8)
    return {
        "rgb": np.stack([o[C.RGB] for o in obs[:k]]),
        "depth": np.stack([o[C.DEPTH] for o in obs[:k]]).astype(np.float16),
        "intrinsics": np.stack([o[C.INTRINSICS] for o in obs[:k]]),
        "extrinsics": np.stack([o[C.EXTRINSICS] for o in obs[:k]]),
        "proprio": hist.astype(np.float32),
        "action": result.keyposes[:, None].astype(np.float32),
        "role_config": np.full(k, ROLE_CONFIGS.index(result.role_config), dtype=np.int8),
        "step": np.arange(k, dtype=np.int16),
        "seed": np.full(k, result.seed, dtype=np.int64),
        "roles": np.tile(roles, (k, 1)),
    }


def run_episode_job(task: str, role_config: str, seed: int, settings: StoreSettings) -> tuple[bool, Any]:
    """``(True, rows)`` for a successful expert episode recorded as ``settings`` say, ``(False, reason)``
    otherwise."""
    from biroad.sim import make, run_expert

    s = settings
    key = (task, role_config, s.cameras, s.image_size)
    if key not in _ENVS:
        _ENVS[key] = make(task, role_config=role_config, cameras=s.cameras, image_size=s.image_size, point_cloud=False)
    env = _ENVS[key]
    result = run_expert(task, role_config=role_config, seed=seed, env=env, perturb=s.perturb, push_scale=s.push_scale)
    if not result.success:
        return False, f"{result.failure_reason}: {result.detail}" if result.detail else str(result.failure_reason)
    return True, episode_rows(result, s.nhist)


class _Inline:
    """A future computed when asked for (``workers=1``: no processes)."""

    def __init__(self, fn: Callable[..., Any], args: tuple) -> None:
        self._fn, self._args = fn, args

    def result(self) -> Any:
        return self._fn(*self._args)

    def cancel(self) -> bool:
        return True


# -- one split ---------------------------------------------------------------------------------


def _collect_split(
    cfg: CollectConfig, split: str, submit: Callable[..., Future | _Inline], progress: bool
) -> tuple[int, int, int]:
    target = cfg.episodes_for(split)
    perturb, push_scale = cfg.recovery_for(split)
    from biroad.sim import get_task

    settings = StoreSettings(
        split=split,
        tasks=cfg.tasks,
        cameras=cfg.cameras,
        image_size=cfg.image_size,
        nhist=cfg.nhist,
        perturb=perturb,
        push_scale=push_scale,
        experts=tuple(get_task(t).expert_version for t in cfg.tasks),
    )

    meta = {
        "instructions": {t: get_task(t).instruction for t in cfg.tasks},
        "roles": {t: list(get_task(t).roles) for t in cfg.tasks},
        "seed_ranges": {c: [seed_range(split, c).start, seed_range(split, c).stop] for c in ROLE_CONFIGS},
        "order": "round-robin over (task, configuration) streams; the k-th success of a stream's seed range",
    }
    store = DemoStore.create_or_open(store_path(cfg.out, split), settings, meta)
    streams = [(t, c) for t in range(len(cfg.tasks)) for c in range(2)]
    done = {s: 0 for s in streams}
    next_seed = {s: seed_range(split, ROLE_CONFIGS[s[1]]).start for s in streams}
    tries = {s: 0 for s in streams}
    fails = {s: 0 for s in streams}
    for t, c, seed, _, _ in store.manifest.episodes:
        done[(t, c)] += 1
        next_seed[(t, c)] = max(next_seed[(t, c)], seed + 1)
        tries[(t, c)] += 1
    for t, c, seed, _ in store.manifest.failures:
        next_seed[(t, c)] = max(next_seed[(t, c)], seed + 1)
        tries[(t, c)] += 1
        fails[(t, c)] += 1
    slots = [(k, s) for k in range(target) for s in streams if k >= done[s]]
    if not slots:
        return store.num_episodes, 0, 0

    outstanding: dict[tuple[int, int], deque] = {s: deque() for s in streams}

    def schedule(s: tuple[int, int]) -> None:
        rng = seed_range(split, ROLE_CONFIGS[s[1]])
        seed = next_seed[s]
        if seed >= rng.stop:
            raise RuntimeError(f"{split}: the seed range of {cfg.tasks[s[0]]}/{ROLE_CONFIGS[s[1]]} is exhausted")
        next_seed[s] = seed + 1
        job = submit(run_episode_job, cfg.tasks[s[0]], ROLE_CONFIGS[s[1]], seed, settings)
        outstanding[s].append((seed, job))

    bar = None
    if progress:
        bar = progress_bar(
            total=len(slots) + sum(done.values()),
            initial=sum(done.values()),
            desc=f"collect {split}",
            unit="ep",
        )
    new = new_fail = 0
    lookahead = 0  # slots[lookahead:] have no seed scheduled yet
    max_inflight = max(2, 3 * cfg.workers)
    try:
        for i, (_, s) in enumerate(slots):
            while True:
                if not outstanding[s]:
                    schedule(s)
                lookahead = max(lookahead, i + 1)
                while lookahead < len(slots) and sum(map(len, outstanding.values())) < max_inflight:
                    schedule(slots[lookahead][1])
                    lookahead += 1
                seed, fut = outstanding[s].popleft()
                ok, payload = fut.result()
                tries[s] += 1
                if ok:
                    payload["task_id"] = np.full(len(payload["step"]), s[0], dtype=np.int16)
                    store.append_episode(payload, task_id=s[0], role_config=s[1], seed=seed)
                    new += 1
                    break
                store.record_failure(task_id=s[0], role_config=s[1], seed=seed, reason=str(payload))
                fails[s] += 1
                new_fail += 1
                if tries[s] >= 20 and fails[s] > MAX_FAILURE_RATE * tries[s]:
                    raise RuntimeError(
                        f"the expert of {cfg.tasks[s[0]]}/{ROLE_CONFIGS[s[1]]} failed {fails[s]} of {tries[s]} "
                        f"episodes (last: seed {seed}, {payload}); fix the task before collecting"
                    )
                if bar is not None:
                    bar.set_postfix(failures=sum(fails.values()), refresh=False)
            if bar is not None:
                bar.update(1)
    finally:
        for q in outstanding.values():
            for _, fut in q:
                fut.cancel()
        if bar is not None:
            bar.close()
    return store.num_episodes, new, new_fail


def collect(cfg: CollectConfig, *, progress: bool = True) -> CollectReport:
    """Collect (or resume collecting) every split of ``cfg``; see the module docstring."""
    from biroad.sim import get_task

    for t in cfg.tasks:
        get_task(t)
    if len(set(cfg.tasks)) != len(cfg.tasks) or not cfg.tasks:
        raise ValueError(f"tasks must be distinct and not empty, got {list(cfg.tasks)}")
    for split in cfg.splits:
        if split not in (TRAIN, VAL):
            raise ValueError(
                f"collect writes the splits 'train' and 'val', got {split!r} (eval episodes are "
                "seeds only: biroad.data.eval_episodes)"
            )
    if cfg.workers < 1:
        raise ValueError(f"workers must be >= 1, got {cfg.workers}")
    report = CollectReport()
    start = time.perf_counter()
    pool = None
    if cfg.workers > 1:
        pool = ProcessPoolExecutor(cfg.workers, mp_context=mp.get_context("spawn"), initializer=_init_worker)

        def submit(fn, *args):
            return pool.submit(fn, *args)
    else:

        def submit(fn, *args):
            return _Inline(fn, args)

    try:
        for split in cfg.splits:
            committed, new, failed = _collect_split(cfg, split, submit, progress)
            report.committed[split], report.new[split], report.failures[split] = committed, new, failed
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    report.seconds = time.perf_counter() - start
    return report


def resolve_tasks(names: Sequence[str]) -> tuple[str, ...]:
    """``["all"]`` -> every registered task; otherwise the names, checked."""
    from biroad.sim import get_task, list_tasks

    if list(names) == ["all"]:
        return tuple(list_tasks())
    for n in names:
        get_task(n)
    return tuple(names)


__all__ = ["CollectConfig", "CollectReport", "StoreError", "collect", "episode_rows", "resolve_tasks"]
