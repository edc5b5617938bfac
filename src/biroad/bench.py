"""Named, resumable experiments: collect, train, evaluate, report (``biroad bench NAME``).

Each experiment writes into ``<root>/<name>/``::

    data/                 train.zarr, val.zarr (biroad collect); an experiment with ``pool`` uses that experiment's
                          folder instead, so both train and validate on the same episodes
    runs/<method>-<comp>/ one training run per method and composition (``-seed<S>`` appended for a
                          training seed other than the experiment's, ``biroad bench NAME --seeds``)
    eval/<method>-<comp>/ its evaluation records and results
    results.json          every method and composition together (the results-file schema)
    report/               summary and per-task tables (Markdown, LaTeX, TSV) and the bar plot
    timings.json          seconds per stage, and ``wall``: the calls' time summed, less than the stages' sum
                          when trainings run side by side (``jobs``), more when parts ran at the same time; a
                          record's ``train_seconds`` is the run's own time instead (its last checkpoint's, summed
                          over the sessions it was trained in, ``Trainer.trained_seconds``)
    parts/<part>/         results.json and report/ of a part (``methods``, ``compositions``: ``biroad bench NAME
                          --methods dp3 act --compositions 50_50``), whose runs are the whole experiment's; on
                          seeds other than the experiment's the part's name ends in them (``...-seed0+1``)

Trainings run one after another, or ``jobs`` at a time in separate processes that share the cores
(``biroad bench NAME --jobs N``): a small model uses a few cores better side by side than through one
training's threads (docs/policies.md). The thread count changes float rounding, so a run is reproducible
for a given ``jobs``, not across values of it. With ``jobs``, a run trained while the pool is still busy
(trainings, or another run's evaluation) is evaluated in it, on the cores it leaves; the last one after the
pool, on every core (an episode's policy runs on one thread wherever it is played, so its outcome does not
depend on where).

Every stage resumes: collection and evaluation continue where they stopped, a finished training run is
skipped and an unfinished one resumed. Running the same command again therefore only does what is
missing, and then prints the tables. Training seeds (``seeds``) add runs on the same pool and evaluation
episodes: the tables then give each number as the mean over seeds, with intervals over seeds and episodes.
Adding a seed later keeps every run already there.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from biroad.eval.results import Results

try:
    import fcntl
except ImportError:  # not on Windows: calls side by side may then lose a timing
    fcntl = None

__all__ = [
    "EXPERIMENTS",
    "QUICK_EPISODES",
    "Experiment",
    "MethodSpec",
    "method_slugs",
    "run_experiment",
    "run_pretrained",
    "select_part",
]


@dataclass(frozen=True)
class MethodSpec:
    """One method of an experiment: a policy with overrides and data options.

    ``home``: the experiment whose ``runs/`` and ``eval/`` hold this method's runs (the same run, trained and
    evaluated once for both experiments); ``per_task``: one model per task family, each trained and evaluated on
    its family alone (PerAct2's protocol), one method in the tables."""

    policy: str = "flow_actor"
    overrides: dict[str, Any] = field(default_factory=dict)
    augment: str | None = None
    oversample: bool = False
    home: str | None = None
    per_task: bool = False
    mirror_consistency: float = 0.0  # the weight of a mirror-consistency penalty (``TrainConfig``)


@dataclass(frozen=True)
class Experiment:
    name: str
    description: str
    methods: tuple[MethodSpec, ...]
    compositions: tuple[str, ...]
    tasks: tuple[str, ...] | None = None  # None: every registered task family
    pool: str | None = None  # another experiment whose pool (data/) this one shares; None: its own
    train_episodes: int = 95  # collected per task and configuration
    val_episodes: int = 10
    perturb: float = 0.0  # m: recovery demonstrations in the training pool (``biroad collect --perturb``)
    push_scale: float = 0.0  # pushers on their way displaced too, by this fraction (``biroad collect --push-scale``)
    eval_episodes: int = 50  # per task and configuration
    preset: str = "cpu"
    steps: int | None = None  # None: the preset's default
    batch_size: int | None = None
    val_every: int = 500
    seed: int = 0
    image_size: int = 128


# Recovery demonstrations (``biroad collect --perturb``, m) for the experiments trained at the cpu preset's full
# budget: states a little off the expert's path, labelled with the way back (measured: docs/data.md)
RECOVERY = 0.015
# Pushers on their way displaced too, by this fraction of that noise (``biroad collect --push-scale``)
PUSH = 1 / 3

# The weight of the mirror-consistency baseline's penalty against the flow loss (L1 of velocities, as the loss's
# position and rotation terms): one, not tuned
MIRROR_CONSISTENCY = 1.0

FLOW = MethodSpec()
FLOW_BIROAD = MethodSpec(overrides={"biroad": "biroad", "biroad_placement": "full", "biroad_mode": "residual"})
PI0 = MethodSpec(policy="pi0")
PI0_BIROAD = MethodSpec(policy="pi0", overrides={"biroad": "biroad"})  # the suffix's last layer and the head
DP3 = MethodSpec(policy="dp3")
ACT = MethodSpec(policy="act")
PERACT2 = MethodSpec(policy="peract2", per_task=True)  # "trained separately for each task" (the paper)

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
        "and the param-matched MLP at the full placement, against the plain flow actor (cpu preset), on main-flow's "
        "pool and held-out episodes; the plain actor and full are main-flow's runs (trained once for both)",
        methods=(
            replace(FLOW, home="main-flow"),
            MethodSpec(overrides={"biroad": "biroad", "biroad_mode": "direct"}),
            *(
                MethodSpec(overrides={"biroad": "biroad", "biroad_placement": p})
                for p in ("early", "middle", "late", "middle_late")
            ),
            MethodSpec(overrides={"biroad": "paired_mlp", "biroad_placement": "full"}),
            replace(FLOW_BIROAD, home="main-flow"),
        ),
        pool="main-flow",
        perturb=RECOVERY,
        push_scale=PUSH,
        compositions=("95_5",),
    ),
    "data-baselines": Experiment(
        name="data-baselines",
        description="the supplementary's data-level baselines at 95:5: arm-swap augmentation and minority "
        "oversampling, with the exact mirror augmentation and a mirror-consistency loss beside them, against the "
        "flow actor and + BiRoAD, on main-flow's pool and held-out episodes (those two are main-flow's runs)",
        methods=(
            replace(FLOW, home="main-flow"),
            MethodSpec(augment="arm_swap"),
            MethodSpec(oversample=True),
            MethodSpec(augment="mirror"),
            MethodSpec(mirror_consistency=MIRROR_CONSISTENCY),
            replace(FLOW_BIROAD, home="main-flow"),
        ),
        pool="main-flow",
        perturb=RECOVERY,
        push_scale=PUSH,
        compositions=("95_5",),
    ),
    "main-flow": Experiment(
        name="main-flow",
        description="flow actor vs + BiRoAD (full, residual) at 50:50 and 95:5 on every family, cpu preset, "
        "50 + 50 evaluation episodes per family (the paper's main comparison for 3DFA)",
        methods=(FLOW, FLOW_BIROAD),
        perturb=RECOVERY,
        push_scale=PUSH,
        compositions=("50_50", "95_5"),
    ),
    "budget": Experiment(
        name="budget",
        description="flow actor vs + BiRoAD at 95:5 on every family with twice the cpu preset's training steps "
        "(12,000), on main-flow's pool and held-out episodes: is the paper's 95:5 gain a matter of training budget? "
        "(its runs against main-flow's 6,000-step ones of the same seed)",
        methods=(FLOW, FLOW_BIROAD),
        pool="main-flow",
        perturb=RECOVERY,
        push_scale=PUSH,
        compositions=("95_5",),
        steps=12_000,  # twice the flow actor's cpu preset (a test checks it)
    ),
    "main-pi0": Experiment(
        name="main-pi0",
        description="the π0-style VLA (from scratch) vs + BiRoAD (the suffix's last layer and the head) at 50:50 and "
        "95:5 on every family, cpu preset, on main-flow's pool and held-out episodes (the paper's main comparison "
        "for π0)",
        methods=(PI0, PI0_BIROAD),
        pool="main-flow",
        perturb=RECOVERY,
        push_scale=PUSH,
        compositions=("50_50", "95_5"),
    ),
    "main": Experiment(
        name="main",
        description="the paper's Table 1: DP3, ACT, PerAct2 (one model per family), π0-arch. ± BiRoAD and 3DFA ± "
        "BiRoAD at 50:50 and 95:5 on every family, cpu preset, on main-flow's pool and held-out episodes; the π0 "
        "and 3DFA rows are main-pi0's and main-flow's runs (trained once for both)",
        methods=(
            DP3,
            ACT,
            PERACT2,
            replace(PI0, home="main-pi0"),
            replace(PI0_BIROAD, home="main-pi0"),
            replace(FLOW, home="main-flow"),
            replace(FLOW_BIROAD, home="main-flow"),
        ),
        pool="main-flow",
        perturb=RECOVERY,
        push_scale=PUSH,
        compositions=("50_50", "95_5"),
    ),
}


def _say(*lines: object) -> None:
    """A status line or table of a bench, printed whatever ``progress`` says and flushed at once: ``progress``
    turns off the bars only, so a bench run in the background with ``--no-progress`` still logs what it does."""
    print(*lines, flush=True)


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower().replace("π", "pi")).strip("-")


def _check_seeds(seeds: int | Sequence[int]) -> tuple[int, ...]:
    """The training seeds as a tuple of distinct whole numbers, or a ValueError that says what was expected."""
    seeds = (seeds,) if isinstance(seeds, int) else tuple(seeds)
    bad = [s for s in seeds if isinstance(s, bool) or not isinstance(s, int) or s < 0]
    if not seeds or bad or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct whole numbers >= 0, at least one (e.g. 0 1 2), got {list(seeds)}")
    return seeds


def _seed_note(seed: int, seeds: tuple[int, ...]) -> str:
    return f", seed {seed}" if len(seeds) > 1 else ""


def _done_steps(run_dir: Path) -> int:
    last = run_dir / "last.json"
    return json.loads(last.read_text())["step"] if last.is_file() else 0


def _set_aside_unsaved(run_dir: Path) -> None:
    """A run folder without a checkpoint (stopped before its first save) can neither resume nor start again: move it
    to ``<experiment>/stale/<run>-<time>`` (kept, not deleted) so the run starts afresh."""
    if not run_dir.is_dir() or (run_dir / "last.json").is_file():
        return
    from biroad.train import check_unlocked

    check_unlocked(run_dir)  # a training that has not saved yet is not a stale folder: refused, with who holds it
    stale = run_dir.parent.parent / "stale" / f"{run_dir.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    stale.parent.mkdir(parents=True, exist_ok=True)
    run_dir.rename(stale)
    _say(f"   {run_dir} holds no checkpoint (stopped before its first save): moved to {stale}; training it afresh")


def _pool_tasks(data: Path, tasks: tuple[str, ...], exp: Experiment) -> tuple[str, ...]:
    """The families the experiment's pool is collected with: ``tasks``, or, where the pool already holds more
    families than ``tasks`` (a part restricted with ``--tasks``), the pool's own, so it is reused as it is. Only
    methods trained one model per family can take such a subset: a multitask model on fewer families would be
    another run in the whole's folder."""
    from biroad.data import open_dataset, store_path

    train_store = store_path(data, "train")
    if not (train_store / "zarr.json").is_file():
        return tasks
    held = open_dataset(train_store, check_values=False).tasks
    if held == tasks or not set(tasks) < set(held):
        return tasks  # the same families, or others: collect (and let the store say what differs)
    multitask = [_label(m, exp.preset) for m in exp.methods if not m.per_task]
    if multitask:
        raise ValueError(
            f"--tasks {' '.join(tasks)}: the pool under {data} holds {', '.join(held)}, and "
            f"{', '.join(multitask)} train one model on all of them, so a subset of families would be another run "
            "in the whole's folder; restrict --tasks only for methods trained per family (e.g. --methods peract2), "
            "or run the subset under another --root"
        )
    return held


def _check_same_run(run_dir: Path, cfg: Any) -> None:
    """Refuse to resume or reuse a run folder that another training configuration made (a shared ``home``)."""
    path = run_dir / "config.json"
    if not path.is_file():
        return
    saved = json.loads(path.read_text()).get("train", {})
    want = _settings_json(cfg)
    from biroad.train import SPEED_FIELDS

    skip = {"out", *SPEED_FIELDS}  # how a run is computed, not what it learns
    diff = sorted(k for k in want if k not in skip and k in saved and saved[k] != want[k])
    if diff:
        theirs = ", ".join(f"{k}={saved[k]!r}" for k in diff)
        raise ValueError(
            f"{run_dir} was trained with other settings ({theirs}); this experiment asks for "
            + ", ".join(f"{k}={want[k]!r}" for k in diff)
            + ": run it under another --root, or give the same settings"
        )


def _settings_json(cfg: Any) -> dict[str, Any]:
    """A training config's resolved settings as JSON (what a run folder's config.json holds under ``train``)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg.resolved()), default=list))


def _run_identity(cfg: Any) -> dict[str, Any]:
    """What a training run learns from, as JSON: its resolved training settings less where it is written and how it
    is computed (``SPEED_FIELDS``), and its policy's config at the preset (the preset's values, not only its name).
    Where the data is does not count here: the pool's digest does (``_provenance``)."""
    from biroad.policies import get_policy
    from biroad.policies.base import config_to_dict
    from biroad.train import SPEED_FIELDS

    train = _settings_json(cfg)
    for k in ("out", "data", "val", *SPEED_FIELDS):
        train.pop(k, None)
    policy = config_to_dict(get_policy(cfg.policy).make_config(cfg.preset, **cfg.policy_overrides))
    return {"train": train, "policy_config": json.loads(json.dumps(policy, default=list))}


_MISSING = object()


def _added_field_defaults(policy: str) -> dict[str, dict[str, Any]]:
    """The class defaults of the training settings and of ``policy``'s config, as JSON: what a field added to either
    after a results file was written stands for in that file (a new option defaults to the old behaviour)."""
    from biroad.policies import get_policy
    from biroad.train import TrainConfig

    def as_json(obj: Any) -> dict[str, Any]:
        out = {}
        for f in dataclasses.fields(obj):
            if f.default is not dataclasses.MISSING:
                out[f.name] = f.default
            elif f.default_factory is not dataclasses.MISSING:
                out[f.name] = f.default_factory()
        return json.loads(json.dumps(out, default=list))

    return {"train": as_json(TrainConfig), "policy_config": as_json(get_policy(policy).config)}


# the fields of a run's provenance (a results record's ``meta["bench"]``) that must agree for ``--reuse``
_REUSE_FIELDS = (
    ("pool", "another pool"),
    ("train", "other training settings"),
    ("policy_config", "another policy config"),
)


def _run_seconds(run_dir: Path) -> float | None:
    """The run's own training time (its last checkpoint's ``seconds``, summed over the segments it was trained in,
    ``Trainer.trained_seconds``), or None where its checkpoints predate keeping it."""
    path = run_dir / "last.json"
    seconds = json.loads(path.read_text()).get("seconds") if path.is_file() else None
    return float(seconds) if seconds is not None else None


def _bench_meta(
    experiment: str,
    run_dir: Path,
    eval_dir: Path,
    prov: dict[str, Any],
    spent: dict[str, float],
    pool_platforms: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """A record's ``meta["bench"]``: which run of which experiment it is and what the run was made from (the pool's
    digest, its settings), the code that trained it (its config.json's, None before runs recorded it; a resumed run
    as ``A, resumed at step N on B``) and the code that played its evaluation's episodes (``A + B`` when resumed
    on other code, None when the folder predates the record), with its training time: the run's own
    (``_run_seconds``), else what this root timed (``--reuse`` reads it), and the platforms that collected the
    training pool and played the evaluation (``biroad._code.platform_info``; a pool's digest is one platform's)."""
    from biroad._code import code_version
    from biroad.eval.rollout import evaluation_codes, evaluation_platforms

    seconds = _run_seconds(run_dir)
    if seconds is None:  # a run whose checkpoints predate keeping it: this root's timings (a killed segment is lost)
        seconds = spent.get(f"train/{run_dir.name}")
    trained = json.loads((run_dir / "config.json").read_text()).get("code") or {}
    trained_commit = last = trained.get("commit")
    for leg in trained.get("resumed", []):  # a resume on the code of the leg before it changes nothing
        if leg.get("commit") != last:
            trained_commit = f"{trained_commit}, resumed at step {leg.get('step')} on {leg.get('commit')}"
            last = leg.get("commit")
    codes = evaluation_codes(eval_dir)
    return {
        "experiment": experiment.partition(":")[0],
        "run": run_dir.name,
        **prov,
        "trained_commit": trained_commit,
        "commit": " + ".join(str(c) for c in codes) if codes else None,
        "biroad_version": code_version()["biroad_version"],
        "train_seconds": round(seconds, 1) if seconds is not None else None,
        "platform": {"pool": pool_platforms or None, "evaluation": evaluation_platforms(eval_dir) or None},
    }


def _load_reuse(paths: Sequence[str | Path]) -> dict[tuple[str, str, int, str], list[tuple[Any, str]]]:
    """The records of committed results files (``--reuse``) by (method, composition, training seed, run), each with
    the file it came from. A record without a bench provenance cannot stand for a run: it is kept under run ``""``
    so that the check can say so."""
    found: dict[tuple[str, str, int, str], list[tuple[Any, str]]] = {}
    for path in paths:
        for rec in Results.load(path).records:
            run = (rec.meta.get("bench") or {}).get("run", "")
            found.setdefault((rec.method, rec.composition, rec.train_seed, run), []).append((rec, str(path)))
    return found


def _refuse_other_platform_pool(
    found: dict[tuple[str, str, int, str], list[tuple[Any, str]]],
    exp: Experiment,
    seeds: Sequence[int],
    data: Path,
) -> None:
    """Before a pool is collected for ``--reuse``: a ValueError where every record of this experiment's runs in the
    files says its pool was collected on another SIMD level than this machine's. A pool collected again on another
    platform differs in its last bits (its digest with them), so ``_reusable`` would refuse those records, after the
    collection (many minutes); this says so first. Records that do not record their pool's platform pass."""
    from biroad._code import platform_info
    from biroad.data import store_path
    from biroad.eval.results import pool_simd

    if (store_path(data, "train") / "zarr.json").is_file():
        return  # the pool is here: its digest decides, exactly
    wanted = {(_label(m, exp.preset), c, s) for m in exp.methods for c in exp.compositions for s in seeds}
    made_on: dict[str, set[str]] = {}  # file -> the SIMD levels its wanted records' pools were collected on
    for (label, comp, seed, _), hits in found.items():
        if (label, comp, seed) in wanted:
            for rec, path in hits:
                made_on.setdefault(path, set()).add(pool_simd(rec.meta.get("bench") or {}) or "")
    here_on = platform_info()["simd"]
    if made_on and all("" not in levels and here_on not in levels for levels in made_on.values()):
        there = "; ".join(f"{path}: {', '.join(sorted(levels))}" for path, levels in sorted(made_on.items()))
        raise ValueError(
            f"--reuse: the records this run would take stand on a pool collected on another platform ({there}); "
            f"this machine is {here_on}, and a pool collected again on another platform differs in its floating "
            "point's last bits, so its digest would not match theirs after the collection. Run the experiment on "
            f"a machine of that SIMD level, or leave the file out to train those runs here (pool under {data})"
        )


def _reusable(
    found: dict[tuple[str, str, int, str], list[tuple[Any, str]]],
    label: str,
    comp: str,
    seed: int,
    run: str,
    want: dict[str, Any],
    eval_tasks: Sequence[str],
    n_eval: int,
) -> list[Any] | None:
    """The committed records that stand for run ``run`` (``--reuse``): None when no file holds it; a ValueError, with
    what differs and the way out, when one does but they were made on another pool, with other settings or on other
    held-out episodes (training it here instead would be a surprise hour of compute)."""
    from biroad._code import platform_info
    from biroad.data import eval_episodes
    from biroad.eval.results import pool_simd
    from biroad.roles import ROLE_CONFIGS

    hits = found.get((label, comp, seed, run), [])
    where = f"{label} at {comp}, seed {seed} (run {run})"
    if not hits:
        legacy = found.get((label, comp, seed, ""), [])
        if legacy:
            raise ValueError(
                f"--reuse {legacy[0][1]}: its records of {label} at {comp}, seed {seed} carry no bench provenance "
                "(pool digest, training settings; results files written before biroad bench recorded them), so "
                "they cannot stand for a run; leave the file out to train the run here"
            )
        return None
    files = sorted({f for _, f in hits})
    by_file = {f: {(r.task, r.role_config): r for r, g in hits if g == f} for f in files}
    if any(by_file[f] != by_file[files[0]] for f in files[1:]):
        raise ValueError(f"--reuse: {where} is in {' and '.join(files)}, with different records; give one of them")
    # the same records in several files (a run shared by two studies' files) are one run's: take them once
    recs = list(by_file[files[0]].values())
    # a field the file predates counts as its default (the code that made the file behaved so); a pool has none
    defaults = {**_added_field_defaults(want["train"]["policy"]), "pool": {}}
    for rec in recs:
        prov = rec.meta["bench"]
        for key, what in _REUSE_FIELDS:
            theirs, ours = prov.get(key) or {}, want[key]
            keys = sorted(
                k
                for k in set(theirs) | set(ours)
                if theirs.get(k, defaults[key].get(k, _MISSING)) != ours.get(k, _MISSING)
            )
            if keys:
                diff = "; ".join(f"{k}: {theirs.get(k)!r} there, {ours.get(k)!r} here" for k in keys[:6])
                made_on = pool_simd(prov)
                here_on = platform_info()["simd"]
                hint = ""
                if key == "pool" and made_on != here_on:  # the same collection elsewhere: other last bits
                    hint = (
                        f" (collected on {made_on or 'a machine it does not record'}, this one is {here_on}: a pool "
                        "collected again on another platform differs in its floating point's last bits)"
                    )
                raise ValueError(
                    f"--reuse {files[0]}: {where} was made with {what} ({diff}){hint}; it cannot stand for this "
                    "run: leave the file out to train the run here, or run the experiment as that file's was"
                )
    have = {(r.task, r.role_config): r for r in recs}
    need = [(t, rc) for t in eval_tasks for rc in ROLE_CONFIGS]
    missing = [f"{t}/{rc}" for t, rc in need if (t, rc) not in have]
    if missing:
        raise ValueError(f"--reuse {files[0]}: {where} has no records of {', '.join(missing)}")
    out = []
    for t, rc in need:
        rec = have[t, rc]
        seeds = [e.get("seed") for e in rec.episodes or []]
        wanted = eval_episodes(t, rc, n_eval)
        if len(seeds) > n_eval and seeds[:n_eval] == wanted:
            # evaluated on more of the same held-out range: its first n_eval episodes are the ones this call would
            # play (a checkpoint's episode is deterministic), so the record stands for the run, trimmed to them
            bench = {**rec.meta["bench"], "episodes_of": len(seeds)}
            rec = replace(
                rec, episodes=tuple(rec.episodes[:n_eval]), success_rate=None, meta={**rec.meta, "bench": bench}
            )
        elif seeds != wanted:
            raise ValueError(
                f"--reuse {files[0]}: {where} was evaluated on {len(seeds)} episodes of {t}/{rc} (seeds "
                f"{seeds[:1]}...), this call on the first {n_eval} of the held-out range: give --episodes "
                f"{len(seeds)} to reuse it, or leave the file out"
            )
        out.append(rec)
    return out


def _train_job(cfg: Any, threads: int) -> float:
    """One training run in a process of its own (``jobs > 1``); returns its seconds."""
    import torch

    from biroad.train import train

    torch.set_num_threads(threads)
    t0 = time.perf_counter()
    train(cfg, resume=_done_steps(Path(cfg.out)) > 0)
    return time.perf_counter() - t0


def _eval_job(ecfg: Any) -> float:
    """A finished run's evaluation in a process of the trainings' pool (``jobs > 1``); returns its seconds."""
    from biroad.eval.rollout import evaluate

    t0 = time.perf_counter()
    evaluate(ecfg)  # each runner on one thread (``rollout._load_runner``), as everywhere
    return time.perf_counter() - t0


def _train_side_by_side(todo: list, jobs: int, timings: _Timings, evals: dict[str, Any] | None = None) -> None:
    """Train ``todo`` ``jobs`` at a time. ``evals`` (run key -> its ``EvalConfig``): a run trained while the pool
    is still busy (others train or wait to, or a run is evaluated there) is evaluated in the same pool, behind every
    training still waiting, so the cores it leaves are not idle while the last ones train or while another run is
    evaluated; its episodes are on disk for the caller's ``evaluate`` to find. The run trained when nothing else is
    left in the pool is for the caller, which evaluates it on every core; so is a failed evaluation here (the caller
    plays what is missing)."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    jobs = min(jobs, len(todo))
    threads = max(1, cores // jobs)
    evals = evals or {}
    also = "; a run trained while the pool is busy is evaluated on the cores it leaves" if evals else ""
    _say(f"   {len(todo)} trainings, {jobs} at a time, {threads} thread(s) each{also}")
    with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn")) as pool:
        pending = {
            pool.submit(_train_job, replace(tcfg, progress=False), threads): ("train", label, key, comp, tcfg.seed)
            for label, key, comp, _, run_dir, tcfg in todo
        }
        run_dirs = {key: run_dir for _, key, _, _, run_dir, _ in todo}
        failed = []
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                stage, label, key, comp, seed = pending.pop(fut)
                what = f"{label} at {comp}, seed {seed}"
                try:
                    seconds = fut.result()
                except Exception as e:  # say so now; the others go on
                    if stage == "train":  # then the bench stops
                        failed.append(f"{what}: {e}")
                        _say(f"   training {what} FAILED: {e} (the others go on)")
                    else:  # the caller evaluates it again, where the error stops the bench
                        _say(f"   evaluating {what} beside the trainings failed: {e} (tried again after them)")
                    continue
                timings.add(f"{stage}/{key}", seconds)
                if stage == "eval":
                    _say(f"   evaluated {what} in {seconds / 60:.1f} min, beside the trainings")
                    continue
                run_seconds = _run_seconds(run_dirs[key])
                took = f"{run_seconds / 60:.1f} min" if run_seconds is not None else f"{seconds / 60:.1f} min this call"
                _say(f"   trained {what} in {took}")
                busy = any(not f.done() for f in pending)  # others train, wait to, or are evaluated here
                if key in evals and busy:  # the last one, with the pool idle, is evaluated after it on every core
                    ecfg = replace(evals[key], workers=max(1, min(evals[key].workers, threads)), progress=False)
                    pending[pool.submit(_eval_job, ecfg)] = ("eval", label, key, comp, seed)
    if failed:
        raise RuntimeError("trainings failed: " + "; ".join(failed))


class _Timings:
    """An experiment's ``timings.json``: seconds per stage (``collect``, ``train/<run>``, ``eval/<run>``) and
    ``wall``, summed over every call. Each change is added to what the file holds when it is written, so calls
    running side by side (parts of one experiment) keep each other's figures."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.started = time.perf_counter()
        self.wall_saved = 0.0  # this call's wall time already in the file

    def add(self, key: str | None = None, seconds: float = 0.0) -> dict[str, float]:
        from biroad._io import atomic_write_text

        with open(self.path.with_name(self.path.name + ".lock"), "a") as lock:
            if fcntl is not None:  # one call's read-add-write at a time
                fcntl.flock(lock, fcntl.LOCK_EX)
            data: dict[str, float] = json.loads(self.path.read_text()) if self.path.is_file() else {}
            if key is not None:
                data[key] = data.get(key, 0.0) + seconds
            wall = time.perf_counter() - self.started
            data["wall"] = data.get("wall", 0.0) + wall - self.wall_saved
            self.wall_saved = wall
            atomic_write_text(self.path, json.dumps(data, indent=1))
        return data

    def save(self) -> dict[str, float]:
        return self.add()

    def timed(self, key: str, fn):
        t0 = time.perf_counter()
        out = fn()
        self.add(key, time.perf_counter() - t0)
        return out


def _label(spec: MethodSpec, preset: str) -> str:
    """The method's label in the tables (``method_label``: its policy, overrides and data options)."""
    from biroad.policies import get_policy
    from biroad.train import TrainConfig, method_label

    cfg = TrainConfig(
        data="",
        val="",
        out="",
        policy=spec.policy,
        preset=preset,
        policy_overrides=dict(spec.overrides),
        augment=spec.augment,
        oversample=spec.oversample,
        mirror_consistency=spec.mirror_consistency,
    )
    return method_label(spec.policy, get_policy(spec.policy).make_config(preset, **spec.overrides), cfg)


def method_slugs(exp: Experiment) -> list[str]:
    """The names of ``exp``'s methods for ``run_experiment(methods=...)`` (``biroad bench --methods``): the slug of
    each method's label at the experiment's preset, e.g. ``dp3``, ``3dfa-biroad``."""
    return [_slug(_label(spec, exp.preset)) for spec in exp.methods]


def select_part(
    exp: Experiment, methods: Sequence[str] | None = None, compositions: Sequence[str] | None = None
) -> Experiment | None:
    """``exp`` narrowed to some of its methods and compositions (named ``<experiment>:<part>``), or ``None`` for the
    whole experiment; a name it does not have is a ValueError that lists the ones it has."""
    if not methods and not compositions:
        return None
    slugs = method_slugs(exp)
    chosen = list(dict.fromkeys(methods or slugs))
    comps = list(dict.fromkeys(compositions or exp.compositions))
    for what, asked, known in (("method", chosen, slugs), ("composition", comps, list(exp.compositions))):
        bad = [x for x in asked if x not in known]
        if bad:
            raise ValueError(f"{exp.name} has no {what} {', '.join(map(repr, bad))}; its {what}s: {', '.join(known)}")
    keep = tuple(m for m, slug in zip(exp.methods, slugs, strict=True) if slug in chosen)
    comps = [c for c in exp.compositions if c in comps]  # the experiment's order
    part = "+".join(s for s in slugs if s in chosen) + "-" + "+".join(comps)
    return replace(exp, name=f"{exp.name}:{part}", methods=keep, compositions=tuple(comps))


def _eval_options(workers: int, progress: bool, backend: str, ray_address: str | None) -> dict[str, Any]:
    """The ``EvalConfig`` fields that say where and how the episodes run (the same for every model of a call)."""
    return {"workers": workers, "progress": progress, "backend": backend, "ray_address": ray_address}


def run_experiment(
    exp: Experiment,
    root: str | Path = "bench",
    *,
    workers: int = 2,
    progress: bool = True,
    steps: int | None = None,
    eval_episodes: int | None = None,
    tasks: tuple[str, ...] | None = None,
    jobs: int = 1,
    seeds: Sequence[int] | None = None,
    backend: str = "process",
    ray_address: str | None = None,
    compile: bool = False,
    channels_last: bool = False,
    fused_optimizer: bool = True,
    methods: Sequence[str] | None = None,
    compositions: Sequence[str] | None = None,
    reuse: Sequence[str | Path] = (),
) -> Results:
    """Run (or resume) ``exp`` under ``root``; returns the combined results and writes the report.
    ``jobs > 1`` trains that many runs at a time, each in its own process with its share of the cores.
    ``seeds``: the training seeds of every method and composition (default: the experiment's one seed).
    ``backend="ray"`` evaluates on Ray actors (``EvalConfig.backend``; at ``ray_address``, else locally).
    ``compile``, ``channels_last``, ``fused_optimizer``: the trainer's speed options (``TrainConfig``); they change
    float rounding only, so runs trained with or without them are resumed and shared alike.
    ``methods`` (the slugs of the methods' labels, e.g. ``dp3``, ``3dfa-biroad``: ``method_slugs(exp)``) and
    ``compositions``: a part of the experiment, trained and evaluated in the same folders as the whole (a part done is
    not done again by the whole); its tables go to ``<experiment>/parts/<part>/`` and the whole's stay as they are.
    ``reuse``: results files written by this function (a part's ``results.json``, committed), whose records stand
    for runs that are not under ``root`` (another machine's, another session's): each record's ``meta["bench"]``
    says which run it is, the pool's digest (``store_digest``), the run's settings and the code's commit; a run is
    taken from them, neither trained nor evaluated here, only where the pool's digest, the settings and the
    held-out episodes agree (else a ValueError says what differs). A run trained under ``root`` comes first."""
    from biroad._io import atomic_write_text
    from biroad.data import CollectConfig, StoreError, collect, open_dataset, store_digest, store_path
    from biroad.eval.paired import paired_against_bases, paired_table
    from biroad.eval.report import per_task_table, summary_table, write_report
    from biroad.eval.rollout import EvalConfig, evaluate
    from biroad.policies.checkpoint import resolve_checkpoint
    from biroad.sim import list_tasks
    from biroad.train import TrainConfig, train

    if not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be a positive number of trainings side by side, got {jobs!r}")
    seeds = _check_seeds(exp.seed if seeds is None else seeds)
    name = exp.name
    folder = Path(root) / name
    selection = select_part(exp, methods, compositions)
    exp = selection or exp
    folder.mkdir(parents=True, exist_ok=True)
    tasks = tuple(tasks or exp.tasks or list_tasks())
    steps = steps or exp.steps
    n_eval = eval_episodes or exp.eval_episodes
    timings = _Timings(folder / "timings.json")
    timed, save_timings = timings.timed, timings.save

    _say(f"== {exp.name}: {exp.description}")
    _say(f"   tasks {', '.join(tasks)}; results under {folder}")
    data = Path(root) / (exp.pool or name) / "data"
    owner = EXPERIMENTS[exp.pool] if exp.pool else exp  # the experiment whose pool this is: its settings
    pool_tasks = _pool_tasks(data, tasks, exp)
    pool = CollectConfig(
        tasks=pool_tasks,
        out=data,
        train_episodes=owner.train_episodes,
        val_episodes=owner.val_episodes,
        image_size=owner.image_size,
        workers=workers,
        perturb=owner.perturb,
        push_scale=owner.push_scale,
    )
    found = _load_reuse(reuse)
    _refuse_other_platform_pool(found, exp, seeds, data)
    try:
        timed("collect", lambda: collect(pool, progress=progress))
    except StoreError as err:
        raise StoreError(
            f"{err}. The pool under {data} no longer matches this code or these tasks: run the experiment under "
            "another results folder (--root NEW); the runs and results already under this one stay as they are"
        ) from err
    pool_digest = {split: store_digest(store_path(data, split)) for split in ("train", "val")}
    pool_platforms = open_dataset(store_path(data, "train"), check_values=False).attrs.get("platforms")
    plans = []  # (label, key, composition, seed, run folder, training config, eval folder, eval tasks)
    # a composition's methods of one seed next to each other: trained side by side, they share the machine alike
    for comp, seed, spec in ((c, s, m) for c in exp.compositions for s in seeds for m in exp.methods):
        home = Path(root) / (spec.home or name)
        if spec.home and spec.home not in EXPERIMENTS:
            raise KeyError(f"method home {spec.home!r} is not an experiment; known: {', '.join(EXPERIMENTS)}")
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
            mirror_consistency=spec.mirror_consistency,
            steps=steps,
            batch_size=exp.batch_size,
            val_every=exp.val_every,
            ckpt_every=exp.val_every,
            seed=seed,
            progress=progress,
            compile=compile,
            channels_last=channels_last,
            fused_optimizer=fused_optimizer,
        )
        label = _label(spec, exp.preset)
        # the experiment's own seed keeps the folder it always had, so adding seeds reuses its runs
        key = f"{_slug(label)}-{comp}" + ("" if seed == exp.seed else f"-seed{seed}")
        for part in tasks if spec.per_task else (None,):  # per task: one run per family, "<key>-<task>"
            k = key if part is None else f"{key}-{part}"
            run_dir = home / "runs" / k
            run_cfg = replace(tcfg, out=str(run_dir), tasks=tasks if part is None else (part,))
            _check_same_run(run_dir, run_cfg)
            plans.append((label, k, comp, seed, run_dir, run_cfg, home / "eval" / k, run_cfg.tasks))
    todo = []
    reused: dict[str, list[Any]] = {}  # run -> its committed records (``reuse``)
    provenance: dict[str, dict[str, Any]] = {}
    for plan in plans:
        label, key, comp, seed, run_dir, tcfg, _, eval_tasks = plan
        provenance[key] = {"pool": pool_digest, **_run_identity(tcfg)}
        _set_aside_unsaved(run_dir)
        total = tcfg.resolved().steps
        if _done_steps(run_dir) < total and found:
            recs = _reusable(found, label, comp, seed, key, provenance[key], eval_tasks, n_eval)
            if recs is not None:
                made = recs[0].meta["bench"]
                trained = made.get("trained_commit")
                code = f"trained by {trained}" if trained else "trained before runs recorded their code"
                code += f", evaluated by {made.get('commit')}"
                if made.get("episodes_of"):
                    code += f"; the first {n_eval} of its {made['episodes_of']} episodes a configuration"
                _say(f"-- {label} at {comp}{_seed_note(seed, seeds)}: reused (run {key}, {code})")
                reused[key] = recs
                continue
        if _done_steps(run_dir) < total:
            what = label if tcfg.tasks == tasks else f"{label} on {', '.join(tcfg.tasks)}"
            _say(f"-- train {what} at {comp}{_seed_note(seed, seeds)} ({total} steps, {exp.preset} preset)")
            todo.append(plan[:6])
    where_to = _eval_options(workers, progress, backend, ray_address)

    def eval_config(plan: tuple) -> EvalConfig:
        label, _, comp, seed, run_dir, _, eval_dir, eval_tasks = plan
        return EvalConfig(
            str(run_dir), str(eval_dir), eval_tasks, n_eval, method=label, composition=comp, train_seed=seed, **where_to
        )

    if jobs > 1 and len(todo) > 1:
        # on this machine's processes, each run trained here is evaluated in the trainings' pool once trained
        evals = {plan[1]: eval_config(plan) for plan in plans if plan[1] not in reused} if backend == "process" else {}
        _train_side_by_side(todo, jobs, timings, evals)
    else:
        for _, key, _, _, run_dir, tcfg in todo:
            timed(f"train/{key}", lambda tcfg=tcfg, run_dir=run_dir: train(tcfg, resume=_done_steps(run_dir) > 0))
    combined = Results(tasks=list(tasks))
    spent = timings.add()

    def add(rec: Any, meta: dict[str, Any]) -> None:
        combined.add(
            rec.method,
            rec.composition,
            rec.task,
            rec.role_config,
            episodes=list(rec.episodes or []),
            train_seed=rec.train_seed,
            meta=meta,
        )

    for plan in plans:
        label, key, comp, seed, run_dir, _, eval_dir, eval_tasks = plan
        if key in reused:
            for rec in reused[key]:
                add(rec, dict(rec.meta))  # as it was made, its provenance included
            continue
        resolve_checkpoint(run_dir)
        where = "per family" if eval_tasks == tasks else f"of {', '.join(eval_tasks)}"
        _say(f"-- evaluate {label} at {comp}{_seed_note(seed, seeds)} ({n_eval} + {n_eval} episodes {where})")
        ecfg = eval_config(plan)
        res = timed(f"eval/{key}", lambda ecfg=ecfg: evaluate(ecfg))
        made = _bench_meta(name, run_dir, eval_dir, provenance[key], spent, pool_platforms)  # config.json read once
        for rec in res.records:
            add(rec, {**rec.meta, "bench": made})
    # a part's tables (of some methods, compositions or families) beside the whole's, never over them
    part = selection.name.partition(":")[2] if selection else ""
    if set(tasks) != set(exp.tasks or list_tasks()):
        part = f"{part or 'all'}-{'+'.join(tasks)}"
    if part and seeds != (exp.seed,):  # a part on other seeds keeps its own tables: seed 1's beside seeds 0 and 1's
        part = f"{part}-seed{'+'.join(map(str, seeds))}"
    tables = folder / "parts" / part if part else folder
    tables.mkdir(parents=True, exist_ok=True)
    combined.save(tables / "results.json", overwrite=True)  # rebuilt from the evaluation records
    write_report(combined, tables / "report")
    _say("")
    _say(summary_table(combined))
    _say(per_task_table(combined))
    diffs = paired_against_bases(combined)
    if diffs:  # each "X + ..." against X on the same episodes
        paired = paired_table(diffs)
        _say(paired)
        atomic_write_text(tables / "report" / "paired.md", paired + "\n")
    total = save_timings()
    stages = ", ".join(f"{k} {v / 60:.1f}" for k, v in total.items() if k != "wall")
    _say(f"wall time so far: {total['wall'] / 60:.1f} min ({stages})")
    _say(f"report: {tables / 'report'}")
    return combined


# Held-out episodes per family and configuration that ``biroad bench quick`` plays with each shipped model: the
# first of the full run's 50, so the sample is a subset of the episodes the manifest's numbers come from
QUICK_EPISODES = 8


def _full_run(entry: dict[str, Any], name: str) -> tuple[dict[tuple[str, str], list[bool]], bool]:
    """A shipped model's full-run outcomes from its manifest entry, per (family, configuration), and whether they
    are episode by episode (else rebuilt from the counts, which give the same tables but no pairing)."""
    outcomes = entry.get("full_run_outcomes") or {}
    rows = {}
    for task, per_config in sorted(entry.get("full_run", {}).items()):
        for rc, (successes, n) in sorted(per_config.items()):
            seq = outcomes.get(task, {}).get(rc)
            rows[task, rc] = [c == "1" for c in seq] if seq else [True] * successes + [False] * (n - successes)
    if not rows:
        raise ValueError(f"pretrained {name!r}: the manifest has no full-run numbers (full_run) to compare against")
    return rows, bool(outcomes)


def run_pretrained(
    root: str | Path = "bench",
    *,
    names: Sequence[str] | None = None,
    episodes: int = QUICK_EPISODES,
    tasks: tuple[str, ...] | None = None,
    workers: int = 2,
    progress: bool = True,
    backend: str = "process",
    ray_address: str | None = None,
    max_steps: int | None = None,
) -> tuple[Results, Results]:
    """Evaluate the shipped pretrained models (``biroad bench quick``) on the first ``episodes`` held-out episodes
    of every family and configuration, and print the paper's tables beside the full-run numbers of the manifest.
    Returns ``(sample, full_run)``. Records go to ``<root>/quick/pretrained/<name>-<sha8>/`` (a regenerated model
    gets a new folder), so a second call only renders; nothing is trained. ``max_steps``: the keypose limit of an
    episode (default: the evaluation's)."""
    from biroad.eval.report import per_task_table, summary_table, write_report
    from biroad.eval.rollout import EvalConfig, evaluate
    from biroad.policies.pretrained import PREFIX, PretrainedError, list_pretrained, pretrained_entry

    names = list(names or list_pretrained())
    if not names:
        raise PretrainedError(
            "no pretrained checkpoints are shipped in this installation (src/biroad/pretrained/manifest.json, or "
            "BIROAD_PRETRAINED_DIR); `biroad bench quick --train` trains two small models instead"
        )
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive number per family and configuration, got {episodes!r}")
    folder = Path(root) / "quick" / "pretrained"
    _say(
        f"== quick: the shipped pretrained models ({', '.join(names)}), {episodes} + {episodes} held-out episodes "
        "per family, against their full runs; nothing is trained (`biroad bench quick --train` trains instead)"
    )
    sample, full = Results(), Results()
    where_to = _eval_options(workers, progress, backend, ray_address)
    if max_steps is not None:
        where_to["max_steps"] = max_steps
    t0 = time.perf_counter()
    same = compared = 0  # sampled episodes whose outcome is the full run's on the same seed, of those compared
    paired_all = True
    for name in names:
        entry = pretrained_entry(name)
        label, comp, seed = entry.get("method") or name, entry["composition"], int(entry.get("seed", 0))
        digest = entry["sha256"]["model.safetensors"][:8]
        _say(f"-- evaluate {name} ({label} at {comp}, trained {entry.get('steps')} steps on {entry.get('commit')})")
        out = str(folder / f"{name}-{digest}")
        res = evaluate(
            EvalConfig(PREFIX + name, out, tasks, episodes, method=label, composition=comp, train_seed=seed, **where_to)
        )
        reference, paired = _full_run(entry, name)
        paired_all = paired_all and paired
        for rec in res.records:
            sample.add(label, comp, rec.task, rec.role_config, episodes=list(rec.episodes or []), train_seed=seed)
            if (rec.task, rec.role_config) not in reference:
                continue
            ref = reference[rec.task, rec.role_config]
            full.add(label, comp, rec.task, rec.role_config, outcomes=ref, train_seed=seed)
            pairs = list(zip(rec.outcomes or [], ref[:episodes], strict=False))  # the same seeds, in order
            same += sum(a == b for a, b in pairs)
            compared += len(pairs)
    sample.save(folder / "results.json", overwrite=True)  # rebuilt from the evaluation records
    write_report(sample, folder / "report")
    n_full = max(len(r.episodes or ()) for r in full.records)
    _say("")
    _say(f"The shipped models on {episodes} + {episodes} held-out episodes per family (this machine):")
    _say(summary_table(sample))
    _say(per_task_table(sample))
    _say(f"The same models' full runs ({n_full} + {n_full} per family, recorded in the manifest):")
    _say(summary_table(full))
    if paired_all and compared:
        _say(
            f"episode by episode, this machine's outcomes match the full run's on {same} of {compared} episodes "
            "(the same seeds; a different CPU or thread count rounds differently, so a few may differ)"
        )
    _say(f"wall time: {(time.perf_counter() - t0) / 60:.1f} min; report: {folder / 'report'}")
    return sample, full
