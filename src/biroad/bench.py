"""Named, resumable experiments: collect, train, evaluate, report (``biroad bench NAME``).

Each experiment writes into ``<root>/<name>/``::

    data/                 train.zarr, val.zarr (biroad collect)
    runs/<method>-<comp>/ one training run per method and composition
    eval/<method>-<comp>/ its evaluation records and results
    results.json          every method and composition together (the results-file schema)
    report/               summary and per-task tables (Markdown, LaTeX, TSV) and the bar plot
    timings.json          wall seconds per stage

Every stage resumes: collection and evaluation continue where they stopped, a finished training run is
skipped and an unfinished one resumed. Running the same command again therefore only does what is
missing, and then prints the tables.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from biroad.eval.results import Results

__all__ = ["EXPERIMENTS", "Experiment", "MethodSpec", "run_experiment"]


@dataclass(frozen=True)
class MethodSpec:
    """One method of an experiment: a policy with overrides and data options."""

    policy: str = "flow_actor"
    overrides: dict[str, Any] = field(default_factory=dict)
    augment: str | None = None
    oversample: bool = False


@dataclass(frozen=True)
class Experiment:
    name: str
    description: str
    methods: tuple[MethodSpec, ...]
    compositions: tuple[str, ...]
    tasks: tuple[str, ...] | None = None  # None: every registered task family
    train_episodes: int = 95  # collected per task and configuration
    val_episodes: int = 10
    perturb: float = 0.0  # m: recovery demonstrations in the training pool (``biroad collect --perturb``)
    eval_episodes: int = 50  # per task and configuration
    preset: str = "cpu"
    steps: int | None = None  # None: the preset's default
    batch_size: int | None = None
    val_every: int = 500
    seed: int = 0
    image_size: int = 128


# Recovery demonstrations (``biroad collect --perturb``) for the experiments trained at the cpu preset's full
# budget: at 6,000 steps on eight families they lift the flow actor's mean success from 22% to 56% (README).
RECOVERY = 0.015

FLOW = MethodSpec()
FLOW_BIROAD = MethodSpec(overrides={"biroad": "biroad", "biroad_placement": "full", "biroad_mode": "residual"})

EXPERIMENTS: dict[str, Experiment] = {
    "quick": Experiment(
        name="quick",
        description="two families, a small pool, flow actor vs + BiRoAD trained briefly, evaluated at the "
        "95:5 ratio (19:1 episodes) on a few episodes per configuration; about 6 minutes on 2 cores",
        methods=(FLOW, FLOW_BIROAD),
        compositions=("19_1",),
        tasks=("handover", "pick_up_plate"),
        train_episodes=19,
        val_episodes=3,
        eval_episodes=5,
        steps=500,
        val_every=250,
    ),
    "ablations": Experiment(
        name="ablations",
        description="the paper's ablation table at 95:5: BiRoAD direct, early, middle, late, middle+late, full, "
        "and the param-matched MLP at the full placement, against the plain flow actor (cpu preset)",
        methods=(
            FLOW,
            MethodSpec(overrides={"biroad": "biroad", "biroad_mode": "direct"}),
            *(
                MethodSpec(overrides={"biroad": "biroad", "biroad_placement": p})
                for p in ("early", "middle", "late", "middle_late")
            ),
            MethodSpec(overrides={"biroad": "paired_mlp", "biroad_placement": "full"}),
            FLOW_BIROAD,
        ),
        perturb=RECOVERY,
        compositions=("95_5",),
    ),
    "data-baselines": Experiment(
        name="data-baselines",
        description="the supplementary's data-level baselines at 95:5: arm-swap augmentation and minority "
        "oversampling, with the exact mirror augmentation beside them, against the flow actor and + BiRoAD",
        methods=(
            FLOW,
            MethodSpec(augment="arm_swap"),
            MethodSpec(oversample=True),
            MethodSpec(augment="mirror"),
            FLOW_BIROAD,
        ),
        perturb=RECOVERY,
        compositions=("95_5",),
    ),
    "main-flow": Experiment(
        name="main-flow",
        description="flow actor vs + BiRoAD (full, residual) at 50:50 and 95:5 on every family, cpu preset, "
        "50 + 50 evaluation episodes per family (the paper's main comparison for 3DFA)",
        methods=(FLOW, FLOW_BIROAD),
        perturb=RECOVERY,
        compositions=("50_50", "95_5"),
    ),
}


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def run_experiment(
    exp: Experiment,
    root: str | Path = "bench",
    *,
    workers: int = 2,
    progress: bool = True,
    steps: int | None = None,
    eval_episodes: int | None = None,
    tasks: tuple[str, ...] | None = None,
) -> Results:
    """Run (or resume) ``exp`` under ``root``; returns the combined results and writes the report."""
    from biroad.data import CollectConfig, collect, store_path
    from biroad.eval.report import per_task_table, summary_table, write_report
    from biroad.eval.rollout import EvalConfig, evaluate
    from biroad.sim import list_tasks
    from biroad.train import TrainConfig, train
    from biroad.train.checkpoint import resolve_checkpoint
    from biroad.train.trainer import method_label

    folder = Path(root) / exp.name
    folder.mkdir(parents=True, exist_ok=True)
    tasks = tuple(tasks or exp.tasks or list_tasks())
    steps = steps or exp.steps
    n_eval = eval_episodes or exp.eval_episodes
    timings_path = folder / "timings.json"
    timings: dict[str, float] = json.loads(timings_path.read_text()) if timings_path.is_file() else {}

    def timed(key: str, fn):
        t0 = time.perf_counter()
        out = fn()
        timings[key] = timings.get(key, 0.0) + time.perf_counter() - t0
        timings_path.write_text(json.dumps(timings, indent=1))
        return out

    say = print if progress else (lambda *a, **k: None)
    say(f"== {exp.name}: {exp.description}")
    say(f"   tasks {', '.join(tasks)}; results under {folder}")
    data = folder / "data"
    timed(
        "collect",
        lambda: collect(
            CollectConfig(
                tasks=tasks,
                out=data,
                train_episodes=exp.train_episodes,
                val_episodes=exp.val_episodes,
                image_size=exp.image_size,
                workers=workers,
                perturb=exp.perturb,
            ),
            progress=progress,
        ),
    )
    combined = Results(tasks=list(tasks))
    for comp in exp.compositions:
        for spec in exp.methods:
            from biroad.policies import make_policy

            tcfg = TrainConfig(
                data=str(store_path(data, "train")),
                val=str(store_path(data, "val")),
                out="",
                policy=spec.policy,
                preset=exp.preset,
                policy_overrides=dict(spec.overrides),
                composition=comp,
                tasks=tasks,
                augment=spec.augment,
                oversample=spec.oversample,
                steps=steps,
                batch_size=exp.batch_size,
                val_every=exp.val_every,
                ckpt_every=exp.val_every,
                seed=exp.seed,
                progress=progress,
            )
            label = method_label(spec.policy, make_policy(spec.policy, "debug", **spec.overrides).config, tcfg)
            key = f"{_slug(label)}-{comp}"
            run_dir = folder / "runs" / key
            tcfg = TrainConfig(**{**tcfg.__dict__, "out": str(run_dir)})
            resolved = tcfg.resolved()
            last = run_dir / "last.json"
            done_steps = json.loads(last.read_text())["step"] if last.is_file() else 0
            if done_steps < resolved.steps:
                say(f"-- train {label} at {comp} ({resolved.steps} steps, {exp.preset} preset)")
                timed(f"train/{key}", lambda tcfg=tcfg, last=last: train(tcfg, resume=last.is_file()))
            resolve_checkpoint(run_dir)
            say(f"-- evaluate {label} at {comp} ({n_eval} + {n_eval} episodes per family)")
            res = timed(
                f"eval/{key}",
                lambda run_dir=run_dir, key=key, label=label, comp=comp: evaluate(
                    EvalConfig(
                        checkpoint=str(run_dir),
                        out=str(folder / "eval" / key),
                        tasks=tasks,
                        episodes=n_eval,
                        workers=workers,
                        method=label,
                        composition=comp,
                        train_seed=exp.seed,
                        progress=progress,
                    )
                ),
            )
            for rec in res.records:
                combined.add(
                    rec.method,
                    rec.composition,
                    rec.task,
                    rec.role_config,
                    episodes=list(rec.episodes or []),
                    train_seed=rec.train_seed,
                    meta=dict(rec.meta),
                )
    combined.save(folder / "results.json", overwrite=True)  # rebuilt from the evaluation records
    write_report(combined, folder / "report")
    say("")
    say(summary_table(combined))
    say(per_task_table(combined))
    total = sum(v for k, v in timings.items())
    say(f"wall time so far: {total / 60:.1f} min ({', '.join(f'{k} {v / 60:.1f}' for k, v in timings.items())})")
    say(f"report: {folder / 'report'}")
    return combined
