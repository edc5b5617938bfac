"""One trainer for every policy: single process or DDP (``torchrun``), exact resume.

AdamW (betas 0.9 / 0.95, no weight decay on norms, biases and other 1-D parameters), linear warm-up
then cosine decay, gradient clipping, optional EMA, bf16 autocast on GPUs. The data order is a seeded
permutation per epoch, sharded by rank; with the optimiser, scheduler and RNG states it is saved in
every checkpoint, so ``resume`` continues exactly where the run stopped (two steps + resume + one step
equals three steps straight; tested). Validation every ``val_every`` steps: the offline loss and the
position accuracy within 1 cm (``biroad.eval.offline.offline_metrics``; 3DFA's rule for the best
checkpoint). TensorBoard scalars in ``<out>/tb``, the same as JSON lines in ``<out>/metrics.jsonl``.

``train(cfg)`` runs a ``Trainer``: set-up (data, policy, optimiser), start or resume, then ``step`` per
batch with ``validate`` and ``checkpoint`` at their intervals.
"""

from __future__ import annotations

import copy
import dataclasses
import gc
import json
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from biroad._code import code_version
from biroad._io import atomic_write_text
from biroad._progress import progress_bar
from biroad.data import KeyposeDataset, collate, open_dataset, to_device
from biroad.data.store import StoreSettings
from biroad.eval.offline import offline_metrics
from biroad.nn.weights import load_weights
from biroad.policies.base import Policy, config_to_dict, get_policy, policy_label
from biroad.policies.checkpoint import EMA_WEIGHTS, WEIGHTS
from biroad.train.checkpoint import load_train_state, resolve_checkpoint, save_checkpoint, set_pointer

__all__ = [
    "SPEED_FIELDS",
    "EpochBatchSampler",
    "RunLockedError",
    "TrainConfig",
    "Trainer",
    "check_unlocked",
    "method_label",
    "train",
]

# fields that say how a run is computed, not what it learns (float rounding at most): a run resumes, and an experiment
# reuses it, with other values of them
SPEED_FIELDS = ("num_workers", "device", "progress", "compile", "channels_last", "fused_optimizer")
# fields that may change between a run and its resumption (they do not change the training itself)
_RESUMABLE_CHANGES = ("steps", "val_every", "ckpt_every", "log_every", *SPEED_FIELDS)


@dataclass(frozen=True)
class TrainConfig:
    """A training run. Unset (None) hyperparameters take the preset's defaults (``TrainDefaults`` of the
    policy's registration)."""

    data: str  # the training store (<collect out>/train.zarr)
    out: str  # the run folder (refused if it holds a run, unless resuming)
    val: str | None = None  # the validation store (val.zarr); None: no validation, best = last
    policy: str = "flow_actor"
    preset: str = "cpu"  # debug | cpu | paper
    policy_overrides: dict[str, Any] = field(default_factory=dict)  # e.g. {"biroad": "biroad"}
    composition: str = "50_50"
    tasks: tuple[str, ...] | None = None  # default: every task in the store
    augment: str | None = None  # None | "arm_swap" | "mirror"
    oversample: bool = False
    steps: int | None = None  # where this run stops
    schedule_steps: int | None = None  # the learning-rate schedule's horizon (default: steps)
    batch_size: int | None = None  # per process
    lr: float | None = None
    weight_decay: float = 0.05
    betas: tuple[float, float] = (0.9, 0.95)
    grad_clip: float = 1.0
    warmup_steps: int | None = None
    min_lr_ratio: float = 0.1  # cosine decay to lr * min_lr_ratio
    ema_decay: float | None = None  # e.g. 0.999; None: the preset's default; 0: no EMA
    val_every: int = 500
    ckpt_every: int = 1000
    log_every: int = 25
    seed: int = 0
    num_workers: int = 0  # DataLoader workers per process
    device: str = "auto"  # auto | cpu | cuda
    bf16: bool | None = None  # None: on CUDA only
    method: str | None = None  # the method's name in results (default: derived)
    progress: bool = True
    # a mirror-consistency penalty (EquiBim-style) of this weight: the policy's ``mirror_consistency``; 0: none
    mirror_consistency: float = 0.0
    # speed, not the model: they change float rounding only (benchmarks/train_speed.py measures them)
    compile: bool = False  # torch.compile the training forward and backward
    channels_last: bool = False  # convolution weights and activations in channels-last memory format
    fused_optimizer: bool = True  # AdamW's fused kernel (False: its loop over parameters)

    def resolved(self) -> TrainConfig:
        """Fill the preset's defaults for steps, batch size, learning rate, warm-up and EMA."""
        defaults = get_policy(self.policy).training_defaults(self.preset)
        steps = self.steps if self.steps is not None else defaults.steps
        return dataclasses.replace(
            self,
            steps=steps,
            schedule_steps=self.schedule_steps if self.schedule_steps is not None else steps,
            batch_size=self.batch_size if self.batch_size is not None else defaults.batch_size,
            lr=self.lr if self.lr is not None else defaults.lr,
            warmup_steps=self.warmup_steps if self.warmup_steps is not None else defaults.warmup_steps,
            ema_decay=self.ema_decay if self.ema_decay is not None else defaults.ema_decay,
        )

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["betas"] = list(self.betas)
        d["tasks"] = list(self.tasks) if self.tasks is not None else None
        return d


def method_label(policy: str, config: Any, train: TrainConfig) -> str:
    """The paper's name of a method: "3DFA", "3DFA + BiRoAD", "3DFA + BiRoAD (late)", "... + arm-swap
    augmentation": the policy's name in tables (its registration and config), then the data options."""
    if train.method:
        return train.method
    parts = [policy_label(policy, config)]
    if train.augment == "arm_swap":
        parts.append("arm-swap augmentation")
    elif train.augment == "mirror":
        parts.append("mirror augmentation")
    if train.oversample:
        parts.append("minority oversampling")
    if train.mirror_consistency:
        parts.append("mirror-consistency loss")
    return " + ".join(parts)


class EpochBatchSampler(torch.utils.data.Sampler):
    """Batches of a seeded permutation of the current epoch, this rank's shard, from batch ``start``
    (``set_epoch``); one sampler serves a run's every epoch."""

    def __init__(self, n: int, batch_size: int, *, seed: int, rank: int, world: int, epoch: int = 0, start: int = 0):
        self.n, self.batch_size, self.seed = n, batch_size, seed
        self.rank, self.world = rank, world
        self.num_batches = (n // world) // batch_size
        if self.num_batches == 0:
            raise ValueError(f"{n} training rows cannot fill one batch of {batch_size} on {world} process(es)")
        self.set_epoch(epoch, start)

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        self.epoch, self.start = epoch, start

    def __iter__(self) -> Iterator[list[int]]:
        perm = np.random.default_rng([self.seed, self.epoch]).permutation(self.n)
        mine = perm[self.rank :: self.world]
        for b in range(self.start, self.num_batches):
            yield mine[b * self.batch_size : (b + 1) * self.batch_size].tolist()

    def __len__(self) -> int:
        return self.num_batches - self.start


def _dist() -> tuple[int, int, int]:
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("LOCAL_RANK", 0))


def _device(cfg: TrainConfig, local_rank: int) -> torch.device:
    if cfg.device == "cpu" or (cfg.device == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise RuntimeError("device='cuda' was asked for, but CUDA is not available")
    return torch.device("cuda", local_rank)


def _param_groups(model: nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    decay = [p for p in model.parameters() if p.requires_grad and p.ndim >= 2]
    no_decay = [p for p in model.parameters() if p.requires_grad and p.ndim < 2]
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


def _schedule(cfg: TrainConfig) -> Any:
    total, floor = cfg.schedule_steps, cfg.min_lr_ratio
    warm = max(1, min(cfg.warmup_steps, total // 5))

    def f(step: int) -> float:
        if step < warm:
            return (step + 1) / warm
        progress = min(1.0, (step - warm) / max(1, total - warm))
        return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * progress))

    return f


def _check_resumable(saved: Mapping[str, Any], cfg: TrainConfig) -> None:
    now = cfg.to_json()
    # a field the run's config lacks (it was written before the field existed) had its default
    defaults = TrainConfig(data="", out="").to_json()
    diff = [
        f"{k}: run has {saved.get(k, defaults[k])!r}, asked for {now[k]!r}"
        for k in now
        if k not in _RESUMABLE_CHANGES and saved.get(k, defaults[k]) != now[k]
    ]
    if diff:
        raise ValueError(f"cannot resume {cfg.out} with other settings: {'; '.join(diff)}")


def _gather(t: torch.Tensor, world: int) -> torch.Tensor:
    out = [torch.empty_like(t) for _ in range(world)]
    torch.distributed.all_gather_object(out, t)
    return torch.stack(out)


class _WithMirrorConsistency(nn.Module):
    """The training forward with the policy's mirror-consistency penalty added at its weight."""

    def __init__(self, policy: Policy, cfg: TrainConfig) -> None:
        super().__init__()
        self.policy, self.weight = policy, cfg.mirror_consistency

    def forward(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        loss, info, penalty = self.policy.mirror_consistency(batch)
        return loss + self.weight * penalty, {**info, "loss/mirror_consistency": penalty.item()}


LOCK_FILE = "train.lock"  # held (flock) by the process training the run; the file stays, the lock goes with it


class RunLockedError(RuntimeError):
    """Another process is training the same run folder."""


class _RunLock:
    """An exclusive lock on a run folder while one process trains it, so a second training of the same folder (a
    bench started twice, a stray process of one that was stopped) is refused instead of both writing its
    checkpoints. ``fcntl.flock``: released when the process ends, however it ends; not on Windows."""

    def __init__(self, run_dir: Path) -> None:
        self.file = None
        try:
            import fcntl
        except ImportError:
            return
        self.created = not run_dir.exists()  # a run that then fails to start leaves no folder behind
        run_dir.mkdir(parents=True, exist_ok=True)
        path = run_dir / LOCK_FILE
        f = open(path, "a+")  # noqa: SIM115 (held open for the training's duration)
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.seek(0)
            holder = f.read().strip() or "unknown"
            f.close()
            raise RunLockedError(
                f"{run_dir} is being trained by another process ({holder}); wait for it to finish or stop it "
                "(a bench's trainings run in processes of their own: stop its process group), then run this again"
            ) from None
        import socket

        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()} on {socket.gethostname()} since {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
        f.flush()
        self.file, self.path = f, path

    def release(self, *, started: bool = True) -> None:
        """Give the lock up; a run that did not start (``started=False``) in a folder this lock made takes the
        folder away again, where it holds nothing else."""
        if self.file is None:
            return
        if not started and self.created and [p.name for p in self.path.parent.iterdir()] == [LOCK_FILE]:
            self.path.unlink()
            self.path.parent.rmdir()
        self.file.close()  # closing the file releases the lock
        self.file = None


def check_unlocked(run_dir: str | os.PathLike[str]) -> None:
    """A ``RunLockedError`` if a process is training ``run_dir`` now (before moving or resuming a run folder)."""
    if (Path(run_dir) / LOCK_FILE).is_file():
        _RunLock(Path(run_dir)).release()


def _note_resumed_code(path: Path, step: int) -> None:
    """Add ``{"step": ..., "commit": ...}`` to config.json's ``code["resumed"]``: which code took the run on from
    which step (a run trained across sessions on other commits says so; ``biroad bench`` results record it)."""
    if not path.is_file():
        return
    record = json.loads(path.read_text())
    code = dict(record.get("code") or {})
    code["resumed"] = [*code.get("resumed", []), {"step": step, "commit": code_version()["commit"]}]
    atomic_write_text(path, json.dumps({**record, "code": code}, indent=1, default=str))


class Trainer:
    """One training run (``train`` is the usual way in): ``Trainer(cfg, resume=...)`` sets up the data, the
    policy and the optimiser and starts or resumes the run; ``fit()`` trains to ``cfg.steps``."""

    def __init__(self, cfg: TrainConfig, *, resume: bool = False) -> None:
        self.cfg = cfg = cfg.resolved()
        self.rank, self.world, self.local_rank = _dist()
        if self.world > 1 and not torch.distributed.is_initialized():
            backend = "nccl" if torch.cuda.is_available() and cfg.device != "cpu" else "gloo"
            torch.distributed.init_process_group(backend)
        self.device = _device(cfg, self.local_rank)
        self.run_dir = Path(cfg.out)
        self._lock = _RunLock(self.run_dir) if self.rank == 0 else None
        try:
            self._open(resume)
        except BaseException:
            if self._lock is not None:
                self._lock.release(started=False)
            raise

    def _open(self, resume: bool) -> None:
        has_run = (self.run_dir / "last.json").is_file() or (self.run_dir / "config.json").is_file()
        if has_run and not resume:
            raise FileExistsError(
                f"{self.run_dir} holds a training run; pass --resume to continue it, or choose another --out"
            )
        if resume and not has_run:
            raise FileNotFoundError(f"nothing to resume in {self.run_dir} (no last.json)")
        self._set_up_data()
        self._set_up_model()
        self.step, self.epoch, self.batch_in_epoch, self.best = 0, 0, 0, -1.0
        # the run's training seconds before this segment (``trained_seconds``); None: a run resumed from a checkpoint
        # written before checkpoints kept them, whose earlier segments' time is unknown
        self.seconds_before: float | None = 0.0
        self._t0 = time.perf_counter()  # where the run's clock stands at zero (``fit`` sets it)
        if resume:
            self._resume()
        else:
            self._start()

    # -- set-up --------------------------------------------------------------------------------------

    def _set_up_data(self) -> None:
        cfg = self.cfg
        store = open_dataset(cfg.data, check_values=self.rank == 0)
        self.tasks = list(cfg.tasks) if cfg.tasks is not None else list(store.tasks)
        instructions = tuple(sorted(set(store.attrs.get("instructions", {}).values())))
        # the policy's config first: it says what the data must serve (its action horizon)
        self.entry = get_policy(cfg.policy)
        self.policy_config = self.entry.make_config(
            cfg.preset,
            cameras=tuple(store.settings.cameras),
            image_size=store.settings.image_size,
            nhist=store.settings.nhist,
            instructions=instructions,
            **cfg.policy_overrides,
        )
        horizon = self.entry.data_spec(self.policy_config).action_horizon
        if cfg.mirror_consistency and not hasattr(self.entry.policy, "mirror_consistency"):
            raise ValueError(
                f"policy {cfg.policy!r} has no mirror-consistency loss (a method mirror_consistency(batch)); "
                "train it without --mirror-consistency, or use the flow actor"
            )
        if cfg.mirror_consistency < 0:
            raise ValueError(f"mirror_consistency is a loss weight >= 0, got {cfg.mirror_consistency}")
        self.dataset = KeyposeDataset(
            store,
            composition=cfg.composition,
            tasks=self.tasks,
            augment=cfg.augment,
            oversample=cfg.oversample,
            seed=cfg.seed,
            validate=False,
            action_horizon=horizon,
            mirror_pair=cfg.mirror_consistency > 0,
        )
        self.instructions = self.dataset.instructions_by_task_id()
        self.val_set = None
        if cfg.val is not None:
            vstore = open_dataset(cfg.val, check_values=self.rank == 0)
            if tuple(vstore.tasks) != tuple(store.tasks):
                raise ValueError(f"the validation store holds tasks {vstore.tasks}, the training store {store.tasks}")
            diff = vstore.settings.differences(
                store.settings, ("split", *StoreSettings.RECOVERY), "the training store has"
            )
            if diff:
                raise ValueError(
                    f"the validation store {cfg.val} was collected otherwise than the training store {cfg.data} "
                    f"({'; '.join(diff)}); collect both with the same settings and code"
                )
            self.val_set = KeyposeDataset.whole_store(vstore, self.tasks, action_horizon=horizon)
        self.sampler = EpochBatchSampler(
            len(self.dataset), cfg.batch_size, seed=cfg.seed, rank=self.rank, world=self.world
        )
        self.loader = torch.utils.data.DataLoader(
            self.dataset, batch_sampler=self.sampler, num_workers=cfg.num_workers, collate_fn=collate
        )

    def _set_up_model(self) -> None:
        cfg = self.cfg
        torch.manual_seed(cfg.seed + self.rank)
        self.policy: Policy = self.entry.policy(self.policy_config).to(self.device)
        if cfg.channels_last:
            self.policy.to(memory_format=torch.channels_last)
        self.method = method_label(cfg.policy, self.policy.config, cfg)
        # the fused kernel (CPU and CUDA): every parameter's update in one pass, 6x faster than the loop here
        # (benchmarks/README.md); the same update to float rounding
        fused = {"fused": True} if cfg.fused_optimizer and self.device.type in ("cpu", "cuda") else {}
        self.opt = torch.optim.AdamW(
            _param_groups(self.policy, cfg.weight_decay), lr=cfg.lr, betas=tuple(cfg.betas), **fused
        )
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, _schedule(cfg))
        self.ema = copy.deepcopy(self.policy).eval() if cfg.ema_decay else None
        self.gen = torch.Generator(device=self.device).manual_seed(cfg.seed * 1000 + self.rank)

    def _start(self) -> None:
        """A new run: pretrained weights if the config names them, the normaliser from the training rows, the
        run's config.json."""
        self.policy.load_pretrained()
        self.policy.fit_normalizer(self.dataset.normalizer_stats())
        if self.ema is not None:
            self.ema.load_state_dict(self.policy.state_dict())
        if self.rank == 0:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            record = {
                "train": self.cfg.to_json(),
                "policy": self.cfg.policy,
                "policy_config": config_to_dict(self.policy.config),
                "method": self.method,
                "dataset": self.dataset.summary(),
                "code": code_version(),  # which code trained it (``biroad bench`` results record it)
            }
            (self.run_dir / "config.json").write_text(json.dumps(record, indent=1, default=str))

    def _resume(self) -> None:
        """Weights, optimiser, scheduler, data position and RNG states of the run's last checkpoint."""
        last = resolve_checkpoint(self.run_dir / "last.json")
        meta = json.loads((last / "meta.json").read_text())
        _check_resumable(meta["train_config"], self.cfg)
        load_weights(self.policy, last / WEIGHTS, map_location=self.device)
        if self.ema is not None:
            load_weights(self.ema, last / EMA_WEIGHTS, map_location=self.device)
        state = load_train_state(last)
        self.opt.load_state_dict(state["optimizer"])
        self.sched.load_state_dict(state["scheduler"])
        self.step, self.epoch, self.batch_in_epoch = state["step"], state["epoch"], state["batch_in_epoch"]
        if self.rank == 0:
            _note_resumed_code(self.run_dir / "config.json", self.step)
        self.best = state["best"]
        self.seconds_before = meta.get("seconds")
        rank = self.rank
        torch.set_rng_state(state["torch_rng"][rank] if state["torch_rng"].dim() > 1 else state["torch_rng"])
        self.gen.set_state(state["generator"][rank] if state["generator"].dim() > 1 else state["generator"])

    # -- the loop ------------------------------------------------------------------------------------

    def batches(self) -> Iterator[dict[str, Any]]:
        """Training batches on the device from the current position on, epoch after epoch."""
        while True:
            self.dataset.set_epoch(self.epoch)
            self.sampler.set_epoch(self.epoch, self.batch_in_epoch)
            for batch in self.loader:
                yield to_device(batch, self.device, self.instructions)
            self.epoch, self.batch_in_epoch = self.epoch + 1, 0

    def train_step(self, model: nn.Module, batch: dict[str, Any], use_bf16: bool) -> dict[str, float]:
        """One optimiser step on ``batch`` (``model`` is the policy or its DDP wrapper); returns its scalars."""
        batch["generator"] = self.gen
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=use_bf16):
            loss, info = model(batch)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.cfg.grad_clip)
        self.opt.step()
        self.sched.step()
        if self.ema is not None:
            with torch.no_grad():
                for pe, p in zip(self.ema.parameters(), self.policy.parameters(), strict=True):
                    pe.lerp_(p, 1.0 - self.cfg.ema_decay)
                for be, bp in zip(self.ema.buffers(), self.policy.buffers(), strict=True):
                    be.copy_(bp)
        self.step += 1
        self.batch_in_epoch += 1
        return {"loss": loss.item(), "grad_norm": grad_norm.item(), **info}

    def validate(self) -> dict[str, float]:
        """The offline metrics of the EMA weights (or the weights) on the validation set."""
        assert self.val_set is not None
        return offline_metrics(
            self.ema or self.policy,
            self.val_set,
            batch_size=self.cfg.batch_size,
            device=self.device,
            seed=self.cfg.seed,
        )

    def trained_seconds(self) -> float | None:
        """The run's training time so far, summed over its segments (a run resumed across sessions counts each once,
        up to the checkpoint it was resumed from: steps trained again after a kill count once); None where a segment
        before this one predates checkpoints that kept it."""
        return None if self.seconds_before is None else self._clock()

    def _clock(self) -> float:
        """Seconds on the run's clock: this segment's, counted on from the resumed checkpoint's (0 when unknown)."""
        return time.perf_counter() - self._t0

    def checkpoint(self, metrics: dict[str, float]) -> Path | None:
        """Save the current step (rank 0; every rank's RNG states under DDP) and move the pointers: ``last``, and
        ``best`` where the validation accuracy is at least the best so far (the last without validation)."""
        torch_rng, gen_state = torch.get_rng_state(), self.gen.get_state()
        if self.world > 1:  # every rank's RNG states, so a resumed DDP run is exact too
            torch_rng, gen_state = _gather(torch_rng, self.world), _gather(gen_state, self.world)
        if self.rank != 0:
            return None
        state = {
            "optimizer": self.opt.state_dict(),
            "scheduler": self.sched.state_dict(),
            "step": self.step,
            "epoch": self.epoch,
            "batch_in_epoch": self.batch_in_epoch,
            "best": self.best,
            "torch_rng": torch_rng,
            "generator": gen_state,
        }
        seconds = self.trained_seconds()
        timed = {} if seconds is None else {"seconds": round(seconds, 2)}
        meta = {"metrics": metrics, "train_config": self.cfg.to_json(), "method": self.method, **timed}
        path = save_checkpoint(self.run_dir, self.step, self.policy, ema=self.ema, train_state=state, meta=meta)
        set_pointer(self.run_dir, "last", path, step=self.step, **timed)
        score = metrics.get("val/pos_acc_1cm")
        if score is None and self.cfg.val is None:
            set_pointer(self.run_dir, "best", path, step=self.step, rule="last (no validation set)")
        elif score is not None and score >= self.best:
            self.best = score
            set_pointer(self.run_dir, "best", path, step=self.step, **{"val/pos_acc_1cm": score})
        return path

    def release(self) -> None:
        """Give up the run folder's lock (``train`` does, once ``fit`` returns); a process that ends releases it."""
        if self._lock is not None:
            self._lock.release()

    def fit(self) -> Path:
        """Train from the current step to ``cfg.steps``, validating and saving at their intervals; returns the
        run folder."""
        cfg, rank = self.cfg, self.rank
        if self.step >= cfg.steps:
            if rank == 0:
                print(f"{self.run_dir}: already trained for {self.step} steps (asked for {cfg.steps}); nothing to do")
            return self.run_dir
        model: nn.Module = self.policy if not cfg.mirror_consistency else _WithMirrorConsistency(self.policy, cfg)
        if self.world > 1:
            ids = [self.local_rank] if self.device.type == "cuda" else None
            model = torch.nn.parallel.DistributedDataParallel(self.policy, device_ids=ids)
        if cfg.compile:
            model = torch.compile(model)
        use_bf16 = cfg.bf16 if cfg.bf16 is not None else self.device.type == "cuda"
        self._t0 = time.perf_counter() - (self.seconds_before or 0.0)
        log = _Log(self.run_dir, rank, resume_step=self.step, clock=self._clock)
        bar = None
        if rank == 0 and cfg.progress:
            bar = progress_bar(total=cfg.steps, initial=self.step, desc=f"train {self.method}", unit="it")
        self.policy.train()
        running: dict[str, float] = {}
        batches = self.batches()
        try:
            while self.step < cfg.steps:
                for k, v in self.train_step(model, next(batches), use_bf16).items():
                    running[k] = running.get(k, 0.0) + v
                step = self.step
                if step % cfg.log_every == 0 or step == cfg.steps:
                    n = cfg.log_every if step % cfg.log_every == 0 else step % cfg.log_every
                    means = {f"train/{k}": v / n for k, v in running.items()}
                    means["train/lr"] = self.sched.get_last_lr()[0]
                    log(step, means)
                    running = {}
                    if bar is not None:
                        bar.set_postfix(loss=f"{means['train/loss']:.3f}", refresh=False)
                validating = self.val_set is not None and (step % cfg.val_every == 0 or step == cfg.steps)
                metrics: dict[str, float] = {}
                if validating and rank == 0:
                    metrics = self.validate()
                    log(step, metrics)
                saving = step % cfg.ckpt_every == 0 or step == cfg.steps
                if saving or (self.val_set is not None and step % cfg.val_every == 0):
                    if self.world > 1:
                        torch.distributed.barrier()
                    self.checkpoint(metrics)
                if bar is not None:
                    bar.update(1)
        finally:
            if bar is not None:
                bar.close()
            log.close()
        if self.world > 1:
            torch.distributed.barrier()
            # The DDP wrapper goes first, while the process group is still registered: freed after
            # destroy_process_group, its reducer would free the gloo group under the GIL, whose destructor waits
            # for gloo's worker thread, which may need the GIL: a deadlock at exit (docs/policies.md)
            del model
            gc.collect()
            torch.distributed.destroy_process_group()
        return self.run_dir


class _Log:
    """Scalars to TensorBoard (``<run>/tb``) and to ``<run>/metrics.jsonl`` (rank 0 only), each line with the run's
    training ``seconds`` so far (``clock``: the trainer's, counted on from the resumed checkpoint's)."""

    def __init__(self, run_dir: Path, rank: int, *, resume_step: int, clock: Callable[[], float]) -> None:
        self.path, self.writer, self.clock = run_dir / "metrics.jsonl", None, clock
        if rank == 0:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(run_dir / "tb"), purge_step=resume_step if resume_step else None)

    def __call__(self, step: int, values: dict[str, float]) -> None:
        if self.writer is None:
            return
        for k, v in values.items():
            self.writer.add_scalar(k, v, step)
        with open(self.path, "a") as f:
            f.write(json.dumps({"step": step, "seconds": round(self.clock(), 2), **values}) + "\n")

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def train(cfg: TrainConfig, *, resume: bool = False) -> Path:
    """Train (or resume) the run ``cfg.out``; returns the run folder. A run folder another process is training is
    refused (``RunLockedError``)."""
    trainer = Trainer(cfg, resume=resume)
    try:
        return trainer.fit()
    finally:
        trainer.release()
