"""The ``biroad`` command line: thin wrappers that parse arguments and call the library."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

from biroad import __version__


def _default(config_class: type, name: str):
    """The default of field ``name`` of a config dataclass (so the command line never copies one)."""
    import dataclasses

    f = config_class.__dataclass_fields__[name]
    return f.default_factory() if f.default is dataclasses.MISSING else f.default


def _arg_default(fn, name: str):
    """The default of keyword ``name`` of library function ``fn``."""
    import inspect

    return inspect.signature(fn).parameters[name].default


def _bench_records(results: Any) -> list[dict[str, Any]]:
    """The ``meta.bench`` provenance of each record that has one (written by ``biroad bench``)."""
    return [r.meta["bench"] for r in results.records if isinstance(r.meta.get("bench"), dict)]


def _report(args: argparse.Namespace) -> int:
    from biroad.eval.report import per_task_table, summary_table, write_report
    from biroad.eval.results import Results

    tagged = [path for path, _ in args.tag or []]
    twice = sorted({p for p in tagged if tagged.count(p) > 1})
    if twice:
        raise ValueError(f"--tag names {', '.join(twice)} more than once: give each file one tag")
    results = Results.load_all(args.results, tags=dict(args.tag or []))
    if len(results) == 0:
        raise ValueError(f"{' '.join(args.results)} holds no records; nothing to render")
    pools = sorted({str(b["pool"].get("train"))[:12] for b in _bench_records(results) if b.get("pool")})
    if len(pools) > 1:  # parts of one study made on pools collected apart (another machine, another session)
        print(
            f"note: these records come from {len(pools)} training pools ({', '.join(pools)}): a paired difference "
            "pairs two models of one training seed on one pool's held-out episodes, and the spread over training "
            "seeds includes the pools'",
            file=sys.stderr,
        )
    show_ci = not args.no_ci
    print(summary_table(results, fmt=args.format, show_ci=show_ci))
    print(per_task_table(results, fmt=args.format))
    if args.paired:
        from biroad.eval.paired import paired_differences, paired_table

        # --paired A B, given once or more: one table, a pair's compositions together
        print(paired_table(paired_differences(results, args.paired, strict=True)))
    if args.out is not None:
        written = write_report(results, args.out, show_ci=show_ci, plot=not args.no_plot)
        print("wrote " + ", ".join(str(p) for p in written), file=sys.stderr)
    return 0


def _claims(args: argparse.Namespace) -> int:
    import shlex
    from pathlib import Path

    from biroad._io import atomic_write_text
    from biroad.eval.claims import claims_page, evaluate_claims, provenance, relative_link
    from biroad.eval.results import Results

    files = {
        "main-flow": args.main_flow,
        "main-pi0": args.main_pi0,
        "ablations": args.ablations,
        "data-baselines": args.data_baselines,
    }
    given = {k: v for k, v in files.items() if v is not None}
    if not given and not args.branches:
        raise ValueError(
            "give at least one results file: --main-flow, --main-pi0, --ablations, --data-baselines (each a "
            "`biroad bench` experiment's results.json) or --branches (`biroad analyze branches --out` files)"
        )
    loaded = {k: Results.load_all(v) for k, v in given.items()}
    verdicts = evaluate_claims(
        main_flow=loaded.get("main-flow"),
        main_pi0=loaded.get("main-pi0"),
        ablations=loaded.get("ablations"),
        data_baselines=loaded.get("data-baselines"),
        branches=args.branches,
    )
    links = {k: [relative_link(f, args.out) for f in v] for k, v in given.items()}
    if args.branches:
        links["branches"] = [relative_link(b, args.out) for b in args.branches]
    words = ["biroad", "claims"]
    for k, v in given.items():
        words += [f"--{k}", *v]
    if args.branches:
        words += ["--branches", *args.branches]
    if args.out is not None:
        words += ["--out", args.out]
    sources = {k: provenance(r) for k, r in loaded.items()}
    if args.branches:
        sources["branches"] = f"{len(args.branches)} file(s)"
    page = claims_page(verdicts, links=links, command=shlex.join(words), sources=sources)
    if args.out is None:
        print(page, end="")
        return 0
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise FileExistsError(f"{out} exists; give --overwrite to replace it, or another --out")
    atomic_write_text(out, page)
    for v in verdicts:
        print(f"{v.number}. {v.claim}: {v.verdict}")
    print(f"wrote {out}", file=sys.stderr)
    return 0


def _sim_demo(args: argparse.Namespace) -> int:
    from biroad.sim.video import record_expert_video

    out, result = record_expert_video(
        args.task,
        role_config=args.role_config,
        seed=args.seed,
        out=args.out,
        camera=args.camera,
        size=args.size,
        fps=args.fps,
        overwrite=args.overwrite,
    )
    left, right = result.roles
    status = "succeeded" if result.success else f"failed ({result.failure_reason}: {result.detail})"
    print(
        f"{args.task} / {args.role_config} / seed {args.seed}: the expert {status} in {result.steps} "
        f"keyposes (left arm: {left}, right arm: {right}); wrote {out}"
    )
    return 0 if result.success else 1


def _collect(args: argparse.Namespace) -> int:
    from pathlib import Path

    from biroad.data import CollectConfig, collect, open_dataset, resolve_tasks, store_path

    cfg = CollectConfig(
        tasks=resolve_tasks(args.tasks),
        out=Path(args.out),
        train_episodes=args.train_episodes,
        val_episodes=args.val_episodes,
        cameras=tuple(args.cameras),
        image_size=args.image_size,
        nhist=args.nhist,
        workers=args.workers,
        splits=tuple(args.splits),
        perturb=args.perturb,
        push_scale=args.push_scale,
    )
    report = collect(cfg, progress=not args.no_progress)
    for split in cfg.splits:
        store = open_dataset(store_path(cfg.out, split), check_values=False)
        print(
            f"{split}: {report.committed[split]} episodes, {store.num_rows} rows in {store.path} "
            f"({report.new[split]} new, {report.failures[split]} expert failures skipped this run; "
            f"{len(store.manifest.failures)} recorded in all)"
        )
    print(f"done in {report.seconds:.0f} s with {cfg.workers} worker(s)")
    return 0


def _fraction(text: str) -> float:
    """A number written as a decimal or as a fraction (``1/3``), so a value such as the bench's push scale, a third,
    can be given exactly: ``0.3333`` is a different noise scale and so records a different pool."""
    from fractions import Fraction

    try:
        return float(Fraction(text.strip()))
    except (ValueError, ZeroDivisionError):
        msg = f"expected a number such as 0.25 or a fraction such as 1/3, got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None


def _parse_value(text: str):
    import json

    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


INFERENCE_HELP = (
    "inference settings of the policy, e.g. flow_steps=10 flow_noise=0 (default: the checkpoint's); "
    "fields of the trained architecture are refused"
)


def _settings(items: list[str] | None) -> dict:
    """``--set FIELD=VALUE ...`` -> ``{FIELD: value}`` (values read as JSON where they parse)."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--set takes FIELD=VALUE (a policy config field), got {item!r}")
        key, value = item.split("=", 1)
        out[key] = _parse_value(value)
    return out


def _train(args: argparse.Namespace) -> int:
    from biroad.train import TrainConfig, train

    overrides = {}
    if args.biroad == "none" and (args.placement or args.mode or args.per_stage):
        raise ValueError("--placement, --mode and --per-stage set up BiRoAD: give --biroad biroad (or paired_mlp) too")
    if args.biroad != "none":
        overrides["biroad"] = args.biroad
        given = {"biroad_placement": args.placement, "biroad_mode": args.mode}
        overrides.update({k: v for k, v in given.items() if v is not None})  # else the policy's default
        if args.per_stage:
            overrides["biroad_shared"] = False
    overrides.update(_settings(args.set))
    cfg = TrainConfig(
        data=args.data,
        val=args.val,
        out=args.out,
        policy=args.policy,
        preset=args.preset,
        policy_overrides=overrides,
        composition=args.composition,
        tasks=tuple(args.tasks) if args.tasks else None,
        augment=None if args.augment == "none" else args.augment,
        oversample=args.oversample,
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        ema_decay=args.ema,
        val_every=args.val_every,
        ckpt_every=args.ckpt_every,
        seed=args.seed,
        num_workers=args.workers,
        device=args.device,
        method=args.method,
        progress=not args.no_progress,
        compile=args.compile,
        channels_last=args.channels_last,
        fused_optimizer=args.fused_optimizer,
        mirror_consistency=args.mirror_consistency,
    )
    run = train(cfg, resume=args.resume)
    if int(os.environ.get("RANK", 0)) == 0:
        print(f"run folder: {run} (best checkpoint: {run / 'best.json'})")
    return 0


def _eval(args: argparse.Namespace) -> int:
    from biroad.eval.report import per_task_table, summary_table
    from biroad.eval.rollout import EvalConfig, evaluate

    cfg = EvalConfig(
        checkpoint=args.checkpoint,
        out=args.out,
        tasks=tuple(args.tasks) if args.tasks else None,
        episodes=args.episodes,
        workers=args.workers,
        max_steps=args.max_steps,
        method=args.method,
        videos=args.videos,
        inference=_settings(args.set),
        progress=not args.no_progress,
        backend=args.backend,
        ray_address=args.ray_address,
    )
    results = evaluate(cfg)
    print(summary_table(results))
    print(per_task_table(results))
    print(f"records: {args.out}/episodes.jsonl; results: {args.out}/results.json (render with 'biroad report')")
    return 0


def _rows_out(args: argparse.Namespace):
    """``--out`` of a diagnostic command: refused before the (minutes-long) run if it exists without
    ``--overwrite``; returns a writer of the rows as JSON (a no-op without ``--out``)."""
    import json
    from pathlib import Path

    from biroad._io import atomic_write_text

    out = Path(args.out) if args.out else None
    if out is not None and out.exists() and not args.overwrite:
        raise FileExistsError(f"{out} exists; pass --overwrite to replace it, or choose another --out")

    def write(rows: list) -> None:
        if out is not None:
            text = json.dumps([r.to_dict() for r in rows], indent=1) + "\n"
            atomic_write_text(out, text, overwrite=args.overwrite)  # refuses again if it appeared meanwhile
            print(f"wrote {out}", file=sys.stderr)

    return write


def _keypose_errors(args: argparse.Namespace) -> int:
    from biroad.eval.offline import keypose_error_table, keypose_errors
    from biroad.policies.checkpoint import load_policy

    write = _rows_out(args)
    policy = load_policy(args.checkpoint, inference=_settings(args.set))
    rows = keypose_errors(policy, args.data, tasks=args.tasks, seed=args.seed)
    print(keypose_error_table(rows))
    write(rows)
    return 0


def _over_episodes(args: argparse.Namespace, rows_of, table) -> int:
    """A diagnostic that rolls a checkpoint out per task and configuration: print its table, write its rows."""
    import torch

    from biroad.policies.checkpoint import load_policy

    write = _rows_out(args)
    torch.set_num_threads(1)  # as the evaluation's workers: then these episodes are the evaluation's to the bit
    policy = load_policy(args.checkpoint, inference=_settings(args.set)).eval()
    rows = [r for task in args.tasks for rc in args.configs for r in rows_of(policy, task, rc)]
    print(table(rows))
    write(rows)
    return 0


def _drift(args: argparse.Namespace) -> int:
    from biroad.eval.drift import closed_loop_drift, drift_table

    def rows_of(policy, task: str, rc: str) -> list:
        return closed_loop_drift(policy, task, rc, episodes=args.episodes, max_steps=args.max_steps)

    return _over_episodes(args, rows_of, drift_table)


def _pointing(args: argparse.Namespace) -> int:
    from biroad.eval.drift import closed_loop_drift, pointing_table

    def rows_of(policy, task: str, rc: str) -> list:
        return closed_loop_drift(policy, task, rc, episodes=args.episodes, max_steps=args.max_steps)

    return _over_episodes(args, rows_of, pointing_table)


def _handoff(args: argparse.Namespace) -> int:
    from biroad.eval.drift import expert_handoff, handoff_table

    def rows_of(policy, task: str, rc: str) -> list:
        kw = {"episodes": args.episodes, "max_steps": args.max_steps}
        return expert_handoff(policy, task, rc, expert_steps=args.expert_steps, **kw)

    return _over_episodes(args, rows_of, handoff_table)


def _roles(args: argparse.Namespace) -> int:
    from biroad.eval.drift import first_moves, first_moves_table

    def rows_of(policy, task: str, rc: str) -> list:
        return first_moves(policy, task, rc, episodes=args.episodes)

    return _over_episodes(args, rows_of, first_moves_table)


def _grasps(args: argparse.Namespace) -> int:
    from biroad.eval.drift import first_grasps, first_grasps_table

    def rows_of(policy, task: str, rc: str) -> list:
        return first_grasps(policy, task, rc, episodes=args.episodes, max_steps=args.max_steps)

    return _over_episodes(args, rows_of, first_grasps_table)


def _bench(args: argparse.Namespace) -> int:
    from biroad.bench import EXPERIMENTS, QUICK_EPISODES, run_experiment, run_pretrained
    from biroad.policies.pretrained import list_pretrained

    if args.name not in EXPERIMENTS:
        raise KeyError(f"unknown experiment {args.name!r}; known: {', '.join(EXPERIMENTS)}")
    if args.train and args.name != "quick":
        raise ValueError(f"--train is for `biroad bench quick` only; {args.name} always trains what it lacks")
    if args.name == "quick" and not args.train:
        if list_pretrained():
            if args.methods or args.compositions:
                raise ValueError("quick evaluates the shipped models together: --methods/--compositions need --train")
            run_pretrained(
                args.root,
                episodes=args.episodes or QUICK_EPISODES,
                tasks=tuple(args.tasks) if args.tasks else None,
                workers=args.workers,
                progress=not args.no_progress,
                backend=args.backend,
                ray_address=args.ray_address,
            )
            return 0
        print("no pretrained checkpoints are shipped in this installation: training two small models instead (--train)")
    run_experiment(
        EXPERIMENTS[args.name],
        args.root,
        workers=args.workers,
        progress=not args.no_progress,
        steps=args.steps,
        eval_episodes=args.episodes,
        tasks=tuple(args.tasks) if args.tasks else None,
        jobs=args.jobs,
        seeds=args.seeds,
        backend=args.backend,
        ray_address=args.ray_address,
        compile=args.compile,
        channels_last=args.channels_last,
        fused_optimizer=args.fused_optimizer,
        methods=args.methods,
        compositions=args.compositions,
        reuse=args.reuse or (),
    )
    return 0


def _serve(args: argparse.Namespace) -> int:
    from biroad.policies.checkpoint import load_policy
    from biroad.serve import PolicyServer

    policy = load_policy(args.checkpoint, inference=_settings(args.set))
    server = PolicyServer(policy, host=args.host, port=args.port, max_requests=args.max_requests)
    print(f"serving {policy.name} from {args.checkpoint} on ws://{args.host}:{server.port} (Ctrl-C stops)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        server.stop()
    return 0


def _analyze(args: argparse.Namespace) -> int:
    import json

    from biroad.eval.branches import analyze_branches, branch_tables

    analyses = [
        analyze_branches(run, args.data, tasks=args.tasks, batch_size=args.batch_size) for run in args.checkpoints
    ]
    print(branch_tables(analyses))
    if args.out:
        from biroad._io import atomic_write_text

        atomic_write_text(args.out, json.dumps([a.to_json() for a in analyses], indent=1) + "\n")
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


def _export(args: argparse.Namespace) -> int:
    from biroad.data.lerobot import export_lerobot

    out = export_lerobot(args.store, args.out, fps=args.fps, codec=args.codec)
    print(f"wrote the LeRobot v3.0 dataset {out} (open it with LeRobotDataset(repo_id, root={str(out)!r}))")
    return 0


def _import(args: argparse.Namespace) -> int:
    from biroad.data import open_dataset
    from biroad.data.lerobot import import_lerobot

    out = import_lerobot(args.src, args.out, nhist=args.nhist, split=args.split)
    s = open_dataset(out)
    print(f"wrote the store {out}: {s.num_episodes} episodes, {s.num_rows} rows, tasks {', '.join(s.tasks)}")
    return 0


def _tasks(args: argparse.Namespace) -> int:
    from biroad.sim import get_task, list_tasks

    for name in list_tasks():
        cls = get_task(name)
        print(f"{name:<24} roles: {cls.roles[0]} / {cls.roles[1]:<10} instruction: {cls.instruction!r}")
    return 0


def _diagnostic_args(p: argparse.ArgumentParser, *, episodes: int, max_steps: bool = True, out_help: str = "") -> None:
    """The arguments of a diagnostic that rolls a checkpoint out on evaluation episodes (``_over_episodes``)."""
    from biroad.constants import DEFAULT_MAX_STEPS, ROLE_CONFIGS

    p.add_argument("checkpoint", help="checkpoint folder, run folder (its best) or best.json/last.json")
    p.add_argument("--tasks", nargs="+", required=True, help="task names")
    p.add_argument("--configs", nargs="+", default=list(ROLE_CONFIGS), choices=ROLE_CONFIGS)
    p.add_argument("--episodes", type=int, default=episodes, help="evaluation episodes per task and configuration")
    if max_steps:
        p.add_argument("--max-steps", type=int, default=DEFAULT_MAX_STEPS, help="keyposes per episode at most")
    p.add_argument("--out", default=None, help=out_help or "also write the rows as JSON here")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.add_argument("--set", nargs="*", metavar="FIELD=VALUE", help=INFERENCE_HELP)


def _report_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "results",
        nargs="+",
        help="path of a results JSON file (several: read as one, e.g. an experiment's parts; FILE@SEED,SEED reads "
        "only those training seeds of a file, e.g. to set its seed 0 beside another file's seed 1)",
    )
    p.add_argument(
        "--format",
        choices=("markdown", "latex", "tsv"),
        default="markdown",
        help="format printed to stdout (default: markdown)",
    )
    p.add_argument("--out", default=None, help="also write every format and per_task.png here")
    p.add_argument("--no-ci", action="store_true", help="leave confidence intervals out")
    p.add_argument("--no-plot", action="store_true", help="with --out: skip the PNG plot")
    p.add_argument(
        "--paired",
        nargs=2,
        metavar=("A", "B"),
        action="append",
        default=None,
        help="also print B - A per composition with a paired bootstrap interval (same episodes); give it again "
        "for more pairs, one table",
    )
    p.add_argument(
        "--tag",
        nargs=2,
        action="append",
        metavar=("RESULTS", "TAG"),
        default=None,
        help="label that file's methods 'METHOD [TAG]', to set two studies of the same methods side by side (e.g. "
        "--tag budget.json '12,000 steps' --paired '3DFA' '3DFA [12,000 steps]'); repeatable",
    )


def _claims_args(p: argparse.ArgumentParser) -> None:
    parts = " (or its parts' files, read as one; FILE@SEED,SEED reads only those training seeds of a file)"
    for name in ("main-flow", "main-pi0", "ablations", "data-baselines"):
        p.add_argument(
            f"--{name}", nargs="+", default=None, metavar="RESULTS", help=f"`biroad bench {name}`'s results.json{parts}"
        )
    p.add_argument("--branches", nargs="+", default=None, metavar="JSON", help="`biroad analyze branches --out` files")
    p.add_argument("--out", default=None, help="write the page here (links relative to it) instead of stdout")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")


def _sim_demo_args(p: argparse.ArgumentParser) -> None:
    from biroad.constants import CAMERAS, ROLE_CONFIGS
    from biroad.sim.video import record_expert_video

    default = lambda name: _arg_default(record_expert_video, name)  # noqa: E731
    p.add_argument("task", help="task name (see 'biroad tasks')")
    p.add_argument("--role-config", choices=ROLE_CONFIGS, default=ROLE_CONFIGS[0], help="role configuration")
    p.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    p.add_argument("--out", default="demo.mp4", help="video file, .mp4 or .gif (default demo.mp4)")
    p.add_argument("--camera", choices=CAMERAS, default=default("camera"), help="camera to film from")
    p.add_argument("--size", type=int, default=default("size"), help="image size in pixels (default %(default)s)")
    p.add_argument("--fps", type=int, default=default("fps"), help="frames per second of simulated time")
    p.add_argument("--overwrite", action="store_true", help="replace an existing video file")


def _collect_args(p: argparse.ArgumentParser) -> None:
    from biroad.constants import CAMERAS
    from biroad.data.collection import CollectConfig

    default = lambda name: _default(CollectConfig, name)  # noqa: E731
    p.add_argument("--tasks", nargs="+", default=["all"], help="task names, or 'all' (default)")
    p.add_argument("--out", required=True, help="folder for train.zarr and val.zarr")
    p.add_argument(
        "--workers", type=int, default=default("workers"), help="simulator processes, one per core (default 1)"
    )
    p.add_argument(
        "--train-episodes",
        type=int,
        default=default("train_episodes"),
        help="training pool per task and configuration (default %(default)s)",
    )
    p.add_argument(
        "--val-episodes",
        type=int,
        default=default("val_episodes"),
        help="validation episodes per task and configuration (default %(default)s)",
    )
    p.add_argument("--cameras", nargs="+", default=list(default("cameras")), choices=CAMERAS, help="cameras")
    p.add_argument(
        "--image-size", type=int, default=default("image_size"), help="image side in pixels (default %(default)s)"
    )
    p.add_argument(
        "--nhist",
        type=int,
        default=default("nhist"),
        help="keyposes of proprioception history per row (default %(default)s, as 3DFA); a policy trained on the "
        "store uses the same",
    )
    p.add_argument("--splits", nargs="+", default=list(default("splits")), choices=default("splits"))
    p.add_argument(
        "--perturb",
        type=float,
        default=default("perturb"),
        metavar="METRES",
        help="recovery demonstrations (DART): send arms that hold nothing (open), or a door, lid or drawer, to their "
        "keyposes displaced by this much noise (std per axis, m; e.g. 0.015) and label with the expert's keyposes; "
        "training split only (default 0: clean)",
    )
    p.add_argument(
        "--push-scale",
        type=_fraction,
        default=default("push_scale"),
        metavar="FRACTION",
        help="with --perturb, displace closed, empty grippers (pushers) too, by this fraction of the noise, a "
        "decimal or a fraction (e.g. 1/3, what biroad bench uses; 0.3333 records a different pool; default 0: not "
        "displaced)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _train_args(p: argparse.ArgumentParser) -> None:
    from biroad.data.dataset import AUGMENTS
    from biroad.policies.base import list_policies, list_presets
    from biroad.policies.flow_actor import BIROAD_MODES, BIROAD_VARIANTS, PLACEMENTS
    from biroad.train import TrainConfig

    default = lambda name: _default(TrainConfig, name)  # noqa: E731
    p.add_argument("--data", required=True, help="training store (DIR/train.zarr)")
    p.add_argument("--val", default=None, help="validation store (DIR/val.zarr): picks the best checkpoint")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument(
        "--policy", default=default("policy"), choices=list_policies(), help="registered policy (default %(default)s)"
    )
    p.add_argument("--preset", default=default("preset"), choices=list_presets(), help="size (default %(default)s)")
    p.add_argument("--composition", default=default("composition"), help="A_B: A base, B reversed episodes per family")
    p.add_argument("--tasks", nargs="+", default=None, help="tasks (default: all in the store)")
    p.add_argument("--biroad", choices=["none", *(v for v in BIROAD_VARIANTS if v)], default="none")
    p.add_argument("--placement", default=None, choices=list(PLACEMENTS), help="BiRoAD's stages (default: full)")
    p.add_argument("--mode", default=None, choices=BIROAD_MODES, help="BiRoAD's update (default: residual)")
    p.add_argument("--per-stage", action="store_true", help="one BiRoAD module per stage (default: shared)")
    p.add_argument("--augment", choices=["none", *(a for a in AUGMENTS if a)], default="none")
    p.add_argument("--oversample", action="store_true", help="minority oversampling")
    p.add_argument("--set", nargs="*", help="policy config overrides FIELD=VALUE")
    p.add_argument("--steps", type=int, default=None, help="default: the preset's")
    p.add_argument("--batch-size", type=int, default=None, help="per process (default: the preset's)")
    p.add_argument("--lr", type=float, default=None, help="default: the preset's")
    p.add_argument("--ema", type=float, default=None, help="EMA decay, e.g. 0.999 (default: the preset's; 0: none)")
    p.add_argument("--val-every", type=int, default=default("val_every"))
    p.add_argument("--ckpt-every", type=int, default=default("ckpt_every"))
    p.add_argument("--seed", type=int, default=default("seed"))
    p.add_argument("--workers", type=int, default=default("num_workers"), help="DataLoader workers")
    p.add_argument("--device", default=default("device"), choices=("auto", "cpu", "cuda"))
    p.add_argument("--method", default=None, help="name in results (default derived, e.g. '3DFA + BiRoAD')")
    p.add_argument(
        "--mirror-consistency",
        type=float,
        default=default("mirror_consistency"),
        metavar="WEIGHT",
        help="add a mirror-consistency penalty of this weight (the flow actor; 0: none)",
    )
    _speed_args(p)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--no-progress", action="store_true")


def _eval_args(p: argparse.ArgumentParser) -> None:
    from biroad.eval.rollout import EvalConfig

    default = lambda name: _default(EvalConfig, name)  # noqa: E731
    p.add_argument("checkpoint", help="checkpoint folder, run folder (its best) or best.json/last.json")
    p.add_argument("--out", required=True, help="folder for episodes.jsonl and results.json")
    p.add_argument("--tasks", nargs="+", default=None, help="default: the tasks the policy was trained on")
    p.add_argument(
        "--episodes", type=int, default=default("episodes"), help="per task and configuration (default %(default)s)"
    )
    p.add_argument("--workers", type=int, default=default("workers"), help="simulators at a time (processes or actors)")
    _backend_args(p, default)
    p.add_argument("--max-steps", type=int, default=default("max_steps"), help="keyposes per episode at most")
    p.add_argument("--method", default=None)
    p.add_argument(
        "--videos", type=int, default=default("videos"), help="film the first N episodes per task and configuration"
    )
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--set", nargs="*", metavar="FIELD=VALUE", help=INFERENCE_HELP)


def _backend_args(p: argparse.ArgumentParser, default) -> None:
    from biroad.eval.rollout import BACKENDS

    p.add_argument(
        "--backend",
        choices=BACKENDS,
        default=default("backend"),
        help="where the episodes run: 'process' (a pool here, default) or 'ray' (Ray actors; pip install "
        "'biroad[ray]')",
    )
    p.add_argument(
        "--ray-address",
        default=default("ray_address"),
        help="with --backend ray: the cluster to join (auto, ray://HOST:10001; default: RAY_ADDRESS, else a local Ray)",
    )


def _keypose_errors_args(p: argparse.ArgumentParser) -> None:
    from biroad.eval.offline import keypose_errors

    p.add_argument("checkpoint", help="checkpoint folder, run folder (its best) or best.json/last.json")
    p.add_argument("--data", required=True, help="demonstration store, e.g. DIR/val.zarr")
    p.add_argument("--tasks", nargs="+", default=None, help="default: every task in the store")
    p.add_argument("--seed", type=int, default=_arg_default(keypose_errors, "seed"), help="seed of the flow's noise")
    p.add_argument("--out", default=None, help="also write the rows as JSON here")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.add_argument("--set", nargs="*", metavar="FIELD=VALUE", help=INFERENCE_HELP)


def _handoff_args(p: argparse.ArgumentParser) -> None:
    _diagnostic_args(p, episodes=20)
    p.add_argument(
        "--expert-steps", nargs="+", type=int, required=True, metavar="K", help="keyposes the expert plays, e.g. 0 4 8"
    )


def _speed_args(p: argparse.ArgumentParser) -> None:
    """The trainer's speed options: they change float rounding only (a run resumes with or without them)."""
    p.add_argument("--compile", action="store_true", help="torch.compile the training step (minutes to compile)")
    p.add_argument("--channels-last", action="store_true", help="convolutions in channels-last memory format")
    p.add_argument(
        "--no-fused-optimizer",
        dest="fused_optimizer",
        action="store_false",
        help="AdamW's loop over parameters instead of its fused kernel (the same update to float rounding)",
    )


def _bench_args(p: argparse.ArgumentParser) -> None:
    from biroad.bench import EXPERIMENTS, run_experiment

    default = lambda name: _arg_default(run_experiment, name)  # noqa: E731
    p.description = "Experiments: " + "; ".join(f"{k}: {v.description}" for k, v in EXPERIMENTS.items())
    p.add_argument("name", choices=sorted(EXPERIMENTS), help="experiment")
    p.add_argument("--root", default=default("root"), help="results folder (default ./%(default)s)")
    p.add_argument("--workers", type=int, default=default("workers"), help="simulators at a time (default %(default)s)")
    from biroad.eval.rollout import EvalConfig

    _backend_args(p, lambda name: _default(EvalConfig, name))
    p.add_argument(
        "--jobs",
        type=int,
        default=default("jobs"),
        help="trainings side by side, each with its share of the cores (default %(default)s)",
    )
    p.add_argument("--steps", type=int, default=None, help="training steps (default: the experiment's)")
    p.add_argument("--episodes", type=int, default=None, help="evaluation episodes per task and configuration")
    p.add_argument(
        "--tasks",
        nargs="+",
        default=None,
        help="restrict to these tasks (with a pool already collected for more: a part of methods trained per "
        "family, its runs the whole's)",
    )
    p.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=None,
        help="training seeds of every method and composition (default: the experiment's, 0); each number of the "
        "tables is then the mean over seeds, with intervals over seeds and episodes. Runs already trained are kept",
    )
    p.add_argument(
        "--methods",
        nargs="+",
        default=None,
        help="a part of the experiment: these methods only (the run folders' names, e.g. dp3 act 3dfa-biroad; a "
        "wrong one lists them), trained and evaluated as the whole experiment would; its tables go to "
        "ROOT/NAME/parts/",
    )
    p.add_argument(
        "--compositions", nargs="+", default=None, help="a part of the experiment: these compositions only (e.g. 50_50)"
    )
    p.add_argument(
        "--reuse",
        nargs="+",
        default=None,
        metavar="RESULTS",
        help="results files a bench wrote (a part's results.json, committed; e.g. docs/results/*.json) whose runs "
        "stand for runs not under ROOT: a run is taken from them, neither trained nor evaluated, where the pool's "
        "digest, its training settings and the held-out episodes agree (else it says what differs); the tables "
        "then put them beside the runs trained here",
    )
    p.add_argument(
        "--train",
        action="store_true",
        help="quick only: train two small models from scratch instead of evaluating the shipped pretrained ones",
    )
    _speed_args(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bars (status lines and tables still print)")


def _serve_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", help="checkpoint folder, run folder (its best) or best.json/last.json")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1; 0.0.0.0: all)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000; 0: a free one)")
    p.add_argument("--max-requests", type=int, default=None, help="stop after answering this many observations")
    p.add_argument("--set", nargs="*", metavar="FIELD=VALUE", help=INFERENCE_HELP)


def _analyze_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("what", choices=["branches"], help="branches: BiRoAD's branch probes and activation ratios")
    p.add_argument("checkpoints", nargs="+", help="run or checkpoint folders of policies with BiRoAD")
    p.add_argument("--data", required=True, help="a held-out store (e.g. DIR/val.zarr)")
    p.add_argument("--tasks", nargs="+", default=None, help="default: every task of the store")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--out", default=None, help="also write the analyses as JSON here")


def _export_args(p: argparse.ArgumentParser) -> None:
    from biroad.data import lerobot

    p.add_argument("format", choices=["lerobot"], help="the dataset format (lerobot: LeRobotDataset v3.0)")
    p.add_argument("store", help="a demonstration store (e.g. DIR/train.zarr)")
    p.add_argument("out", help="the new dataset folder (an existing one is refused)")
    p.add_argument(
        "--fps",
        type=int,
        default=_arg_default(lerobot.export_lerobot, "fps"),
        help="frames per second on the video clock (a frame is a keypose; default %(default)s)",
    )
    p.add_argument(
        "--codec",
        choices=sorted(lerobot.VIDEO_CODECS),
        default=lerobot.DEFAULT_VIDEO_CODEC,
        help="video codec: h264 (plays everywhere), lossless (bit-exact frames), av1 (default %(default)s)",
    )


def _import_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("format", choices=["lerobot"], help="the dataset format (lerobot: LeRobotDataset v3.0)")
    p.add_argument("src", help="the dataset folder (as 'biroad export lerobot' writes it)")
    p.add_argument("out", help="the new store path (e.g. DIR/train.zarr; an existing one is refused)")
    p.add_argument(
        "--nhist", type=int, default=None, help="proprioception history per row (default: the exported store's, else 3)"
    )
    p.add_argument(
        "--split",
        choices=["train", "val"],
        default=None,
        help="the store's split (default: the exported store's, else train)",
    )


# name: (help, description, the function adding its arguments, the function running it)
COMMANDS: dict[str, tuple[str, str, Callable[[argparse.ArgumentParser], None], Callable[..., int]]] = {
    "report": (
        "render a results file as the paper's tables (Markdown/LaTeX/TSV) and a bar plot",
        "Render a results file (schema: biroad.eval.results) in the paper's layouts.",
        _report_args,
        _report,
    ),
    "sim-demo": (
        "write a video of a task's scripted expert (.mp4 or .gif)",
        "Film the scripted expert of one episode, so you can watch a task.",
        _sim_demo_args,
        _sim_demo,
    ),
    "collect": (
        "record scripted-expert demonstrations into Zarr stores (train and val splits)",
        "Record demonstrations; resumable: run the same command again to continue.",
        _collect_args,
        _collect,
    ),
    "train": (
        "train a policy on a composition of a demonstration store",
        "Train a policy; --resume continues a run exactly.",
        _train_args,
        _train,
    ),
    "eval": (
        "roll a checkpoint out on the held-out evaluation episodes",
        "Evaluate a checkpoint; resumable (finished episodes are kept).",
        _eval_args,
        _eval,
    ),
    "keypose-errors": (
        "offline errors of a checkpoint on a store, per task, configuration and keypose index",
        "Predict every row of a demonstration store (e.g. DIR/val.zarr) and print the errors per keypose index: a "
        "keypose the policy cannot read from the scene stands out from those that follow from the previous pose.",
        _keypose_errors_args,
        _keypose_errors,
    ),
    "drift": (
        "teacher-forced against closed-loop keypose errors of a checkpoint, per step of evaluation episodes",
        "Run evaluation episodes twice: predicting from the expert's observations (teacher-forced) and in closed "
        "loop, and print per step how far each prediction is from the expert's keypose and how far the arms have "
        "drifted from the expert's path.",
        lambda p: _diagnostic_args(p, episodes=5, out_help="also write the per-step rows as JSON here"),
        _drift,
    ),
    "pointing": (
        "where a pointing flow actor's positions come from: anchor and offset, and whose the offset is",
        "For evaluation episodes, teacher-forced and in closed loop (as drift), split each arm's predicted position "
        "(a flow actor with position_anchor, the cpu preset's) into its anchor, the attention-weighted scene point, "
        "and the offset its head adds; per step, the means against the expert's keypose; and on the reversed "
        "configuration whether each arm's offset is its own base one (bound to the arm) or that of the role it now "
        "has, mirrored (bound to the role). --max-steps 4 keeps to the first keyposes.",
        lambda p: _diagnostic_args(p, episodes=10, out_help="also write the per-step rows as JSON here"),
        _pointing,
    ),
    "handoff": (
        "success of a checkpoint when the expert plays the first k keyposes of each episode",
        "Roll evaluation episodes out with the scripted expert playing the first k keyposes and the policy the rest, "
        "for each k of --expert-steps: success jumps at the keypose the policy cannot play.",
        _handoff_args,
        _handoff,
    ),
    "roles": (
        "which arm takes which part: each arm's first keypose against the expert's, per task and configuration",
        "For evaluation episodes, send each arm where the checkpoint's first keypose says and compare it with the "
        "expert's first keypose for that arm and for the other: an arm sent nearer the other's target does the "
        "other's part (e.g. plays the base roles in a reversed episode after base-heavy training).",
        lambda p: _diagnostic_args(p, episodes=10, max_steps=False),
        _roles,
    ),
    "grasps": (
        "where each arm first takes hold in closed loop, against the expert's grasp, and whether it took",
        "For evaluation episodes in closed loop (the evaluation's seeds, noise and step limit), where each arm is "
        "first sent with its gripper closed against the expert's grasp with that arm (the keypose after which it "
        "first holds something), whether it then holds something, and success in the episodes whose grasps all "
        "took against the others.",
        lambda p: _diagnostic_args(p, episodes=10),
        _grasps,
    ),
    "claims": (
        "the paper's six claims, each confirmed, not confirmed or inconclusive from results files",
        "Decide each of the paper's claims from paired intervals of the results files given (biroad.eval.claims): "
        "a claim whose files are not given is 'not measured'.",
        _claims_args,
        _claims,
    ),
    "bench": (
        "run a named, resumable experiment and print the paper's tables",
        "Run a named experiment.",
        _bench_args,
        _bench,
    ),
    "serve": (
        "serve a checkpoint over a websocket in openpi's protocol (openpi-client's WebsocketClientPolicy)",
        "Serve a policy to robots and other simulators: msgpack observations in, {'actions': (K, 2, 8)} out.",
        _serve_args,
        _serve,
    ),
    "analyze": (
        "what BiRoAD's branches carry: linear role probes and activation ratios (the supplementary's analysis)",
        "Predict every row of a held-out store and probe the projected symmetric and antisymmetric features of each "
        "BiRoAD module for each arm's role; print alpha_S and alpha_A per role configuration.",
        _analyze_args,
        _analyze,
    ),
    "export": (
        "export a demonstration store as a LeRobot dataset (v3.0: parquet, one video per camera)",
        "Export a store for LeRobot's tools: keyposes as actions, roles and configurations as episode metadata.",
        _export_args,
        _export,
    ),
    "import": (
        "read a LeRobot dataset (biroad's features) into a demonstration store",
        "Import a LeRobot v3.0 dataset with biroad's features into a new store that biroad's policies train on.",
        _import_args,
        _import,
    ),
    "tasks": ("list the registered task families", "List the registered task families.", lambda p: None, _tasks),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``biroad`` parser. ``only``: give just that command its arguments (what ``main`` parses; the others
    keep their help line), so a command imports only what its own options need (``report`` no torch)."""
    parser = argparse.ArgumentParser(
        prog="biroad",
        description="Role-adaptive bimanual robot learning: benchmark, policies, metrics.",
    )
    parser.add_argument("--version", action="version", version=f"biroad {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (help, description, add_arguments, run) in COMMANDS.items():
        p = sub.add_parser(name, help=help, description=description)
        p.set_defaults(func=run)
        if only is None or only == name:
            add_arguments(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), "")  # the first word; "" for --help, --version
    parser = build_parser(only=command if command in COMMANDS else "")
    args, extra = parser.parse_known_args(argv)
    if extra and args.command == "report" and not any(e.startswith("-") for e in extra):
        args.results += extra  # files after an option (``report a.json --tag b.json x b.json``) are files too
    elif extra:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        return int(args.func(args))
    except BrokenPipeError:
        # the reader went away (e.g. ``biroad report F | head``): stop quietly; point stdout at devnull so that
        # the interpreter's final flush does not fail again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except (ValueError, KeyError, FileNotFoundError, FileExistsError, RuntimeError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e  # KeyError's str() adds quotes
        print(f"biroad {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
