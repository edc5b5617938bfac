"""One trainer for every policy: single process or DDP (``torchrun``), exact resume.

AdamW (betas 0.9 / 0.95, no weight decay on norms, biases and other 1-D parameters), linear warm-up
then cosine decay, gradient clipping, optional EMA, bf16 autocast on GPUs. The data order is a seeded
permutation per epoch, sharded by rank; with the optimiser, scheduler and RNG states it is saved in
every checkpoint, so ``resume`` continues exactly where the run stopped (two steps + resume + one step
equals three steps straight; tested). Validation every ``val_every`` steps: the offline loss and the
position accuracy within 1 cm (3DFA's rule for the best checkpoint). TensorBoard scalars in
``<out>/tb``, the same as JSON lines in ``<out>/metrics.jsonl``.
"""

from __future__ import annotations

import copy
import dataclasses
import gc
import json
import math
import os
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from biroad._progress import progress_bar
from biroad.data import KeyposeDataset, open_dataset
from biroad.data.store import StoreSettings
from biroad.policies.base import Policy, config_to_dict, get_policy
from biroad.train.checkpoint import (
    CheckpointError,
    load_train_state,
    load_weights,
    resolve_checkpoint,
    save_checkpoint,
    set_pointer,
)

__all__ = ["TrainConfig", "method_label", "offline_metrics", "train"]

# fields that may change between a run and its resumption (they do not change the training itself)
_RESUMABLE_CHANGES = ("steps", "val_every", "ckpt_every", "log_every", "num_workers", "device", "progress")


@dataclass(frozen=True)
class TrainConfig:
    """A training run. Unset (None) hyperparameters take the preset's defaults."""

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
    warmup_steps: int = 200
    min_lr_ratio: float = 0.1  # cosine decay to lr * min_lr_ratio
    ema_decay: float | None = None  # e.g. 0.999
    val_every: int = 500
    ckpt_every: int = 1000
    log_every: int = 25
    seed: int = 0
    num_workers: int = 0  # DataLoader workers per process
    device: str = "auto"  # auto | cpu | cuda
    bf16: bool | None = None  # None: on CUDA only
    method: str | None = None  # the method's name in results (default: derived)
    progress: bool = True

    def resolved(self) -> TrainConfig:
        """Fill the preset's defaults for steps, batch size and learning rate."""
        from biroad.policies.flow_actor import TRAIN_DEFAULTS

        defaults = TRAIN_DEFAULTS.get(self.preset, TRAIN_DEFAULTS["cpu"])
        steps = self.steps if self.steps is not None else defaults["steps"]
        return dataclasses.replace(
            self,
            steps=steps,
            schedule_steps=self.schedule_steps if self.schedule_steps is not None else steps,
            batch_size=self.batch_size if self.batch_size is not None else defaults["batch_size"],
            lr=self.lr if self.lr is not None else defaults["lr"],
        )

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["betas"] = list(self.betas)
        d["tasks"] = list(self.tasks) if self.tasks is not None else None
        return d


def method_label(policy: str, config: Any, train: TrainConfig) -> str:
    """The paper's name of a method: "3DFA", "3DFA + BiRoAD", "3DFA + BiRoAD (late)", ..."""
    if train.method:
        return train.method
    base = {"flow_actor": "3DFA"}.get(policy, policy)
    parts = [base]
    variant = getattr(config, "biroad", None)
    if variant:
        name = "BiRoAD" if variant == "biroad" else "Param.-matched MLP"
        details = [
            d
            for d in (
                getattr(config, "biroad_placement", "full")
                if getattr(config, "biroad_placement", "full") != "full"
                else "",
                "direct" if getattr(config, "biroad_mode", "residual") == "direct" else "",
                "per stage" if not getattr(config, "biroad_shared", True) else "",
                "release bias" if getattr(config, "biroad_antisym_bias", False) else "",
            )
            if d
        ]
        parts.append(name + (f" ({', '.join(details)})" if details else (" (full)" if variant == "paired_mlp" else "")))
    if train.augment == "arm_swap":
        parts.append("arm-swap augmentation")
    elif train.augment == "mirror":
        parts.append("mirror augmentation")
    if train.oversample:
        parts.append("minority oversampling")
    return " + ".join(parts)


# -- data ------------------------------------------------------------------------------------------


class EpochBatchSampler(torch.utils.data.Sampler):
    """Batches of a seeded permutation of epoch ``epoch``, this rank's shard, from batch ``start``."""

    def __init__(self, n: int, batch_size: int, *, seed: int, epoch: int, rank: int, world: int, start: int = 0):
        self.n, self.batch_size, self.seed, self.epoch = n, batch_size, seed, epoch
        self.rank, self.world, self.start = rank, world, start
        per_rank = n // world
        self.num_batches = per_rank // batch_size
        if self.num_batches == 0:
            raise ValueError(f"{n} training rows cannot fill one batch of {batch_size} on {world} process(es)")

    def __iter__(self) -> Iterator[list[int]]:
        perm = np.random.default_rng([self.seed, self.epoch]).permutation(self.n)
        mine = perm[self.rank :: self.world]
        for b in range(self.start, self.num_batches):
            yield mine[b * self.batch_size : (b + 1) * self.batch_size].tolist()

    def __len__(self) -> int:
        return self.num_batches - self.start


def _collate(samples: list[dict[str, Any]]) -> dict[str, Any]:
    return torch.utils.data.default_collate(samples)


def _to_device(batch: Mapping[str, Any], device: torch.device, instructions: list[str]) -> dict[str, Any]:
    out = {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}
    out["instruction"] = [instructions[int(t)] for t in batch["task_id"]]
    return out


def ordered_batches(
    dataset: KeyposeDataset, batch_size: int, device: torch.device, instructions: list[str]
) -> Iterator[dict[str, Any]]:
    """Every row of ``dataset`` in order, in batches on ``device`` with each row's instruction (validation and
    offline errors)."""
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=_collate)
    for batch in loader:
        yield _to_device(batch, device, instructions)


def normalizer_stats(dataset: KeyposeDataset) -> dict[str, torch.Tensor]:
    """Bounds of every position in the training rows (actions and proprioception)."""
    pos = np.concatenate(
        [dataset._data["action"][..., :3].reshape(-1, 3), dataset._data["proprio"][..., :3].reshape(-1, 3)]
    )
    return {"pos_min": torch.from_numpy(pos.min(0)), "pos_max": torch.from_numpy(pos.max(0))}


# -- validation ------------------------------------------------------------------------------------


def whole_store_dataset(store: Any, tasks: list[str]) -> KeyposeDataset:
    """Every episode ``store`` holds for ``tasks`` (the smallest per-task pool sets the count per configuration)."""
    counts = [min(len(store.episodes(t, c)) for t in tasks) for c in (0, 1)]
    if min(counts) == 0:
        raise ValueError(f"{store.path} has no episodes of some task and configuration among {tasks}")
    return KeyposeDataset(store, composition=f"{counts[0]}_{counts[1]}", tasks=tasks, validate=False)


def instructions_by_task_id(dataset: KeyposeDataset) -> list[str]:
    """The instruction of each of the store's tasks, indexed by ``task_id``."""
    of_task = dataset.instructions()
    return [of_task[t] for t in dataset.store.tasks]


def action_errors(pred: torch.Tensor, gt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Keyposes ``(B, 2, 8)`` against the demonstrated ones: position error (m), rotation error (degrees)
    and whether the gripper state is right, each ``(B, 2)``."""
    pred, gt = pred.float(), gt.float()
    pos = (pred[..., :3] - gt[..., :3]).norm(dim=-1)
    dot = (pred[..., 3:7] * gt[..., 3:7]).sum(-1).abs().clamp(max=1.0)
    return pos, (2 * torch.acos(dot)).rad2deg(), (pred[..., 7] > 0.5) == (gt[..., 7] > 0.5)


@torch.no_grad()
def offline_metrics(
    policy: Policy,
    dataset: KeyposeDataset,
    *,
    batch_size: int,
    device: torch.device,
    instructions: list[str],
    seed: int = 0,
) -> dict[str, float]:
    """Loss and keypose accuracy on a dataset: position within 1 cm (both arms counted), errors."""
    was_training = policy.training
    policy.eval()
    gen = torch.Generator(device=device).manual_seed(seed)
    losses, hits, pos_err, rot_err, grip_ok, n = [], 0.0, 0.0, 0.0, 0.0, 0
    for b in ordered_batches(dataset, batch_size, device, instructions):
        b["generator"] = gen
        loss, _, pred = policy.loss_and_predict(b, generator=gen)
        losses.append(float(loss) * len(b["task_id"]))
        d, rot, grip = action_errors(pred, b["action"][:, -1])
        hits += float((d < 0.01).float().sum())
        pos_err += float(d.sum())
        rot_err += float(rot.sum())
        grip_ok += float(grip.float().sum())
        n += d.numel()
    policy.train(was_training)
    rows = n // 2
    return {
        "val/loss": sum(losses) / max(rows, 1),
        "val/pos_acc_1cm": hits / max(n, 1),
        "val/pos_err_cm": 100 * pos_err / max(n, 1),
        "val/rot_err_deg": rot_err / max(n, 1),
        "val/gripper_acc": grip_ok / max(n, 1),
    }


# -- the loop --------------------------------------------------------------------------------------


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
    diff = [
        f"{k}: run has {saved.get(k)!r}, asked for {now[k]!r}"
        for k in now
        if k not in _RESUMABLE_CHANGES and saved.get(k) != now[k]
    ]
    if diff:
        raise ValueError(f"cannot resume {cfg.out} with other settings: {'; '.join(diff)}")


def build_policy(cfg: TrainConfig, dataset: KeyposeDataset) -> Policy:
    entry = get_policy(cfg.policy)
    if cfg.preset not in entry.presets:
        raise KeyError(f"policy {cfg.policy!r} has no preset {cfg.preset!r}; presets: {', '.join(entry.presets)}")
    store = dataset.store
    overrides = {
        "cameras": tuple(store.settings.cameras),
        "image_size": store.settings.image_size,
        "nhist": store.settings.nhist,
        "instructions": tuple(sorted(set(dataset.instructions().values()))),
        **cfg.policy_overrides,
    }
    return entry.policy(entry.presets[cfg.preset](**overrides))


def train(cfg: TrainConfig, *, resume: bool = False) -> Path:
    """Train (or resume) the run ``cfg.out``; returns the run folder."""
    cfg = cfg.resolved()
    rank, world, local_rank = _dist()
    if world > 1 and not torch.distributed.is_initialized():
        backend = "nccl" if torch.cuda.is_available() and cfg.device != "cpu" else "gloo"
        torch.distributed.init_process_group(backend)
    device = _device(cfg, local_rank)
    run_dir = Path(cfg.out)
    has_run = (run_dir / "last.json").is_file() or (run_dir / "config.json").is_file()
    if has_run and not resume:
        raise FileExistsError(f"{run_dir} holds a training run; pass --resume to continue it, or choose another --out")
    if resume and not has_run:
        raise FileNotFoundError(f"nothing to resume in {run_dir} (no last.json)")

    store = open_dataset(cfg.data, check_values=rank == 0)
    tasks = list(cfg.tasks) if cfg.tasks is not None else list(store.tasks)
    dataset = KeyposeDataset(
        store,
        composition=cfg.composition,
        tasks=tasks,
        augment=cfg.augment,
        oversample=cfg.oversample,
        seed=cfg.seed,
        validate=False,
    )
    instructions = instructions_by_task_id(dataset)
    val_set = None
    if cfg.val is not None:
        vstore = open_dataset(cfg.val, check_values=rank == 0)
        if tuple(vstore.tasks) != tuple(store.tasks):
            raise ValueError(f"the validation store holds tasks {vstore.tasks}, the training store {store.tasks}")
        diff = vstore.settings.differences(store.settings, ("split", *StoreSettings.RECOVERY), "the training store has")
        if diff:
            raise ValueError(
                f"the validation store {cfg.val} was collected otherwise than the training store {cfg.data} "
                f"({'; '.join(diff)}); collect both with the same settings and code"
            )
        val_set = whole_store_dataset(vstore, tasks)

    torch.manual_seed(cfg.seed + rank)
    policy = build_policy(cfg, dataset).to(device)
    method = method_label(cfg.policy, policy.config, cfg)
    opt = torch.optim.AdamW(_param_groups(policy, cfg.weight_decay), lr=cfg.lr, betas=tuple(cfg.betas))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _schedule(cfg))
    ema = copy.deepcopy(policy).eval() if cfg.ema_decay else None
    gen = torch.Generator(device=device).manual_seed(cfg.seed * 1000 + rank)
    step, epoch, batch_in_epoch, best = 0, 0, 0, -1.0

    if resume:
        last = resolve_checkpoint(run_dir / "last.json")
        meta = json.loads((last / "meta.json").read_text())
        _check_resumable(meta["train_config"], cfg)
        load_weights(policy, last / "model.safetensors", map_location=device)
        if ema is not None:
            load_weights(ema, last / "ema.safetensors", map_location=device)
        state = load_train_state(last)
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        step, epoch, batch_in_epoch, best = state["step"], state["epoch"], state["batch_in_epoch"], state["best"]
        torch.set_rng_state(state["torch_rng"][rank] if state["torch_rng"].dim() > 1 else state["torch_rng"])
        gen.set_state(state["generator"][rank] if state["generator"].dim() > 1 else state["generator"])
        if step >= cfg.steps:
            if rank == 0:
                print(f"{run_dir}: already trained for {step} steps (asked for {cfg.steps}); nothing to do")
            return run_dir
    else:
        policy.fit_normalizer(normalizer_stats(dataset))
        if ema is not None:
            ema.load_state_dict(policy.state_dict())
        if rank == 0:
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / "config.json").write_text(
                json.dumps(
                    {
                        "train": cfg.to_json(),
                        "policy": cfg.policy,
                        "policy_config": config_to_dict(policy.config),
                        "method": method,
                        "dataset": dataset.summary(),
                    },
                    indent=1,
                    default=str,
                )
            )

    model: nn.Module = policy
    if world > 1:
        model = torch.nn.parallel.DistributedDataParallel(
            policy, device_ids=[local_rank] if device.type == "cuda" else None
        )
    use_bf16 = cfg.bf16 if cfg.bf16 is not None else device.type == "cuda"
    writer = None
    bar = None
    if rank == 0:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(run_dir / "tb"), purge_step=step if resume else None)
        if cfg.progress:
            bar = progress_bar(total=cfg.steps, initial=step, desc=f"train {method}", unit="it")
    metrics_file = run_dir / "metrics.jsonl"
    t_start = time.perf_counter()

    def log(values: dict[str, float]) -> None:
        if rank != 0:
            return
        for k, v in values.items():
            writer.add_scalar(k, v, step)
        with open(metrics_file, "a") as f:
            f.write(json.dumps({"step": step, "seconds": round(time.perf_counter() - t_start, 2), **values}) + "\n")

    def checkpoint(extra: dict[str, float]) -> Path | None:
        nonlocal best
        torch_rng = torch.get_rng_state()
        gen_state = gen.get_state()
        if world > 1:  # every rank's RNG states, so a resumed DDP run is exact too
            torch_rng = _gather(torch_rng, world)
            gen_state = _gather(gen_state, world)
        if rank != 0:
            return None
        state = {
            "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(),
            "step": step,
            "epoch": epoch,
            "batch_in_epoch": batch_in_epoch,
            "best": best,
            "torch_rng": torch_rng,
            "generator": gen_state,
        }
        path = save_checkpoint(
            run_dir,
            step,
            policy,
            ema=ema,
            train_state=state,
            meta={"metrics": extra, "train_config": cfg.to_json(), "method": method},
        )
        set_pointer(run_dir, "last", path, step=step)
        score = extra.get("val/pos_acc_1cm")
        if score is None and cfg.val is None:
            set_pointer(run_dir, "best", path, step=step, rule="last (no validation set)")
        elif score is not None and score >= best:
            best = score
            set_pointer(run_dir, "best", path, step=step, **{"val/pos_acc_1cm": score})
        return path

    policy.train()
    dataset.set_epoch(epoch)
    sampler = EpochBatchSampler(
        len(dataset), cfg.batch_size, seed=cfg.seed, epoch=epoch, rank=rank, world=world, start=batch_in_epoch
    )
    loader = iter(
        torch.utils.data.DataLoader(dataset, batch_sampler=sampler, num_workers=cfg.num_workers, collate_fn=_collate)
    )
    running: dict[str, float] = {}
    try:
        while step < cfg.steps:
            try:
                batch = next(loader)
            except StopIteration:
                epoch, batch_in_epoch = epoch + 1, 0
                dataset.set_epoch(epoch)
                sampler = EpochBatchSampler(
                    len(dataset), cfg.batch_size, seed=cfg.seed, epoch=epoch, rank=rank, world=world
                )
                loader = iter(
                    torch.utils.data.DataLoader(
                        dataset, batch_sampler=sampler, num_workers=cfg.num_workers, collate_fn=_collate
                    )
                )
                continue
            b = _to_device(batch, device, instructions)
            b["generator"] = gen
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=use_bf16):
                loss, info = model(b)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.grad_clip)
            opt.step()
            sched.step()
            if ema is not None:
                with torch.no_grad():
                    for pe, p in zip(ema.parameters(), policy.parameters(), strict=True):
                        pe.lerp_(p, 1.0 - cfg.ema_decay)
                    for be, bp in zip(ema.buffers(), policy.buffers(), strict=True):
                        be.copy_(bp)
            step += 1
            batch_in_epoch += 1
            for k, v in {"loss": loss.item(), "grad_norm": grad_norm.item(), **info}.items():
                running[k] = running.get(k, 0.0) + v
            if step % cfg.log_every == 0 or step == cfg.steps:
                n = cfg.log_every if step % cfg.log_every == 0 else step % cfg.log_every
                means = {f"train/{k}": v / n for k, v in running.items()}
                means["train/lr"] = sched.get_last_lr()[0]
                log(means)
                running = {}
                if bar is not None:
                    bar.set_postfix(loss=f"{means['train/loss']:.3f}", refresh=False)
            extra: dict[str, float] = {}
            if val_set is not None and (step % cfg.val_every == 0 or step == cfg.steps) and rank == 0:
                extra = offline_metrics(
                    ema or policy,
                    val_set,
                    batch_size=cfg.batch_size,
                    device=device,
                    instructions=instructions,
                    seed=cfg.seed,
                )
                log(extra)
            if step % cfg.ckpt_every == 0 or step == cfg.steps or (val_set is not None and step % cfg.val_every == 0):
                if world > 1:
                    torch.distributed.barrier()
                checkpoint(extra)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
    if world > 1:
        torch.distributed.barrier()
        # Free the DDP wrapper while the process group is still registered. Its reducer holds the group: were it
        # freed after destroy_process_group (when this function returns), the group's destructor would run under
        # the GIL and wait for gloo's worker thread, which may need the GIL to release the last collective's
        # tensors, a deadlock at exit (seen once in 56 torchrun runs). The collection frees what a cycle holds.
        del model
        gc.collect()
        torch.distributed.destroy_process_group()
    return run_dir


def _gather(t: torch.Tensor, world: int) -> torch.Tensor:
    out = [torch.empty_like(t) for _ in range(world)]
    torch.distributed.all_gather_object(out, t)
    return torch.stack(out)


__all__ += [
    "CheckpointError",
    "EpochBatchSampler",
    "action_errors",
    "build_policy",
    "instructions_by_task_id",
    "normalizer_stats",
    "whole_store_dataset",
]
