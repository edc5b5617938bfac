"""The ``biroad`` command line: thin wrappers that parse arguments and call the library."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from biroad import __version__


def _report(args: argparse.Namespace) -> int:
    from biroad.eval.report import per_task_table, summary_table, write_report
    from biroad.eval.results import Results

    results = Results.load(args.results)
    if len(results) == 0:
        raise ValueError(f"{args.results} holds no records; nothing to render")
    show_ci = not args.no_ci
    print(summary_table(results, fmt=args.format, show_ci=show_ci))
    print(per_task_table(results, fmt=args.format))
    if args.out is not None:
        written = write_report(results, args.out, show_ci=show_ci, plot=not args.no_plot)
        print("wrote " + ", ".join(str(p) for p in written), file=sys.stderr)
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
    if args.biroad != "none":
        overrides.update(
            biroad=args.biroad, biroad_placement=args.placement, biroad_mode=args.mode, biroad_shared=not args.per_stage
        )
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
    )
    import os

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
    from biroad.train.checkpoint import load_policy

    write = _rows_out(args)
    policy = load_policy(args.checkpoint, inference=_settings(args.set))
    rows = keypose_errors(policy, args.data, tasks=args.tasks, seed=args.seed)
    print(keypose_error_table(rows))
    write(rows)
    return 0


def _over_episodes(args: argparse.Namespace, rows_of, table) -> int:
    """A diagnostic that rolls a checkpoint out per task and configuration: print its table, write its rows."""
    import torch

    from biroad.train.checkpoint import load_policy

    write = _rows_out(args)
    # one thread, as the evaluation's workers: the flow's sums then run in the same order, so these episodes
    # are the evaluation's to the last bit (with 2 threads one of 20 shoebox handoffs came out otherwise)
    torch.set_num_threads(1)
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


def _bench(args: argparse.Namespace) -> int:
    from biroad.bench import EXPERIMENTS, run_experiment

    if args.name not in EXPERIMENTS:
        raise KeyError(f"unknown experiment {args.name!r}; known: {', '.join(EXPERIMENTS)}")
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
    )
    return 0


def _tasks(args: argparse.Namespace) -> int:
    from biroad.sim import get_task, list_tasks

    for name in list_tasks():
        cls = get_task(name)
        print(f"{name:<24} roles: {cls.roles[0]} / {cls.roles[1]:<10} instruction: {cls.instruction!r}")
    return 0


def _episode_diagnostic(
    sub, name: str, *, help: str, description: str, episodes: int, max_steps: bool = True, out_help: str = ""
) -> argparse.ArgumentParser:
    """The parser of a diagnostic that rolls a checkpoint out on evaluation episodes (``_over_episodes``)."""
    from biroad.sim.constants import ROLE_CONFIGS

    parser = sub.add_parser(name, help=help, description=description)
    parser.add_argument("checkpoint", help="checkpoint folder, run folder (its best) or best.json/last.json")
    parser.add_argument("--tasks", nargs="+", required=True, help="task names")
    parser.add_argument("--configs", nargs="+", default=list(ROLE_CONFIGS), choices=ROLE_CONFIGS)
    parser.add_argument("--episodes", type=int, default=episodes, help="evaluation episodes per task and configuration")
    if max_steps:
        parser.add_argument("--max-steps", type=int, default=25)
    parser.add_argument("--out", default=None, help=out_help or "also write the rows as JSON here")
    parser.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    parser.add_argument("--set", nargs="*", metavar="FIELD=VALUE", help=INFERENCE_HELP)
    return parser


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="biroad",
        description="Role-adaptive bimanual robot learning: benchmark, policies, metrics.",
    )
    parser.add_argument("--version", action="version", version=f"biroad {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    rep = sub.add_parser(
        "report",
        help="render a results file as the paper's tables (Markdown/LaTeX/TSV) and a bar plot",
        description="Render a results file (schema: biroad.eval.results) in the paper's layouts.",
    )
    rep.add_argument("results", help="path of a results JSON file")
    rep.add_argument(
        "--format",
        choices=("markdown", "latex", "tsv"),
        default="markdown",
        help="format printed to stdout (default: markdown)",
    )
    rep.add_argument("--out", default=None, help="also write every format and per_task.png here")
    rep.add_argument("--no-ci", action="store_true", help="leave confidence intervals out")
    rep.add_argument("--no-plot", action="store_true", help="with --out: skip the PNG plot")
    rep.set_defaults(func=_report)

    from biroad.sim.constants import CAMERAS, DEFAULT_CAMERAS, FRONT, ROLE_CONFIGS

    demo = sub.add_parser(
        "sim-demo",
        help="write a video of a task's scripted expert (.mp4 or .gif)",
        description="Film the scripted expert of one episode, so you can watch a task.",
    )
    demo.add_argument("task", help="task name (see 'biroad tasks')")
    demo.add_argument("--role-config", choices=ROLE_CONFIGS, default="base", help="role configuration")
    demo.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    demo.add_argument("--out", default="demo.mp4", help="video file, .mp4 or .gif (default demo.mp4)")
    demo.add_argument("--camera", choices=CAMERAS, default=FRONT, help="camera to film from")
    demo.add_argument("--size", type=int, default=256, help="image size in pixels (default 256)")
    demo.add_argument("--fps", type=int, default=25, help="frames per second of simulated time")
    demo.add_argument("--overwrite", action="store_true", help="replace an existing video file")
    demo.set_defaults(func=_sim_demo)

    col = sub.add_parser(
        "collect",
        help="record scripted-expert demonstrations into Zarr stores (train and val splits)",
        description="Record demonstrations; resumable: run the same command again to continue.",
    )
    col.add_argument("--tasks", nargs="+", default=["all"], help="task names, or 'all' (default)")
    col.add_argument("--out", required=True, help="folder for train.zarr and val.zarr")
    col.add_argument("--workers", type=int, default=1, help="simulator processes, one per core (default 1)")
    col.add_argument("--train-episodes", type=int, default=95, help="training pool per task and configuration")
    col.add_argument("--val-episodes", type=int, default=10, help="validation episodes per task and configuration")
    col.add_argument("--cameras", nargs="+", default=list(DEFAULT_CAMERAS), choices=CAMERAS, help="cameras")
    col.add_argument("--image-size", type=int, default=128, help="image side in pixels (default 128)")
    col.add_argument(
        "--nhist",
        type=int,
        default=3,
        help="keyposes of proprioception history per row (default 3, as 3DFA); a policy trained on the store "
        "uses the same",
    )
    col.add_argument("--splits", nargs="+", default=["train", "val"], choices=("train", "val"))
    col.add_argument(
        "--perturb",
        type=float,
        default=0.0,
        metavar="METRES",
        help="recovery demonstrations (DART): send arms that hold nothing (open), or a door, lid or drawer, to their "
        "keyposes displaced by this much noise (std per axis, m; e.g. 0.015) and label with the expert's keyposes; "
        "training split only (default 0: clean)",
    )
    col.add_argument(
        "--push-scale",
        type=_fraction,
        default=0.0,
        metavar="FRACTION",
        help="with --perturb, displace closed, empty grippers (pushers) too, by this fraction of the noise, a "
        "decimal or a fraction (e.g. 1/3, what biroad bench uses; 0.3333 records a different pool; default 0: not "
        "displaced)",
    )
    col.add_argument("--no-progress", action="store_true", help="no progress bar")
    col.set_defaults(func=_collect)

    tr = sub.add_parser(
        "train",
        help="train a policy on a composition of a demonstration store",
        description="Train a policy; --resume continues a run exactly.",
    )
    tr.add_argument("--data", required=True, help="training store (DIR/train.zarr)")
    tr.add_argument("--val", default=None, help="validation store (DIR/val.zarr): picks the best checkpoint")
    tr.add_argument("--out", required=True, help="run folder")
    tr.add_argument("--policy", default="flow_actor", help="registered policy (default flow_actor)")
    tr.add_argument("--preset", default="cpu", help="debug | cpu | paper")
    tr.add_argument("--composition", default="50_50", help="A_B: A base, B reversed episodes per family")
    tr.add_argument("--tasks", nargs="+", default=None, help="tasks (default: all in the store)")
    tr.add_argument("--biroad", choices=("none", "biroad", "paired_mlp"), default="none")
    tr.add_argument("--placement", default="full", help="early | middle | late | middle_late | full")
    tr.add_argument("--mode", default="residual", choices=("residual", "direct"))
    tr.add_argument("--per-stage", action="store_true", help="one BiRoAD module per stage (default: shared)")
    tr.add_argument("--augment", choices=("none", "arm_swap", "mirror"), default="none")
    tr.add_argument("--oversample", action="store_true", help="minority oversampling")
    tr.add_argument("--set", nargs="*", help="policy config overrides FIELD=VALUE")
    tr.add_argument("--steps", type=int, default=None)
    tr.add_argument("--batch-size", type=int, default=None)
    tr.add_argument("--lr", type=float, default=None)
    tr.add_argument("--ema", type=float, default=None, help="EMA decay, e.g. 0.999")
    tr.add_argument("--val-every", type=int, default=500)
    tr.add_argument("--ckpt-every", type=int, default=1000)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--workers", type=int, default=0, help="DataLoader workers")
    tr.add_argument("--device", default="auto", help="auto | cpu | cuda")
    tr.add_argument("--method", default=None, help="name in results (default derived, e.g. '3DFA + BiRoAD')")
    tr.add_argument("--resume", action="store_true")
    tr.add_argument("--no-progress", action="store_true")
    tr.set_defaults(func=_train)

    ev = sub.add_parser(
        "eval",
        help="roll a checkpoint out on the held-out evaluation episodes",
        description="Evaluate a checkpoint; resumable (finished episodes are kept).",
    )
    ev.add_argument("checkpoint", help="checkpoint folder, run folder (its best) or best.json/last.json")
    ev.add_argument("--out", required=True, help="folder for episodes.jsonl and results.json")
    ev.add_argument("--tasks", nargs="+", default=None, help="default: the tasks the policy was trained on")
    ev.add_argument("--episodes", type=int, default=50, help="per task and configuration (default 50)")
    ev.add_argument("--workers", type=int, default=1)
    ev.add_argument("--max-steps", type=int, default=25)
    ev.add_argument("--method", default=None)
    ev.add_argument("--videos", type=int, default=0, help="film the first N episodes per task and configuration")
    ev.add_argument("--no-progress", action="store_true")
    ev.add_argument("--set", nargs="*", metavar="FIELD=VALUE", help=INFERENCE_HELP)
    ev.set_defaults(func=_eval)

    ke = sub.add_parser(
        "keypose-errors",
        help="offline errors of a checkpoint on a store, per task, configuration and keypose index",
        description="Predict every row of a demonstration store (e.g. DIR/val.zarr) and print the errors per "
        "keypose index: a keypose the policy cannot read from the scene stands out from those that follow "
        "from the previous pose.",
    )
    ke.add_argument("checkpoint", help="checkpoint folder, run folder (its best) or best.json/last.json")
    ke.add_argument("--data", required=True, help="demonstration store, e.g. DIR/val.zarr")
    ke.add_argument("--tasks", nargs="+", default=None, help="default: every task in the store")
    ke.add_argument("--seed", type=int, default=0, help="seed of the flow's noise")
    ke.add_argument("--out", default=None, help="also write the rows as JSON here")
    ke.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    ke.add_argument("--set", nargs="*", metavar="FIELD=VALUE", help=INFERENCE_HELP)
    ke.set_defaults(func=_keypose_errors)

    dr = _episode_diagnostic(
        sub,
        "drift",
        help="teacher-forced against closed-loop keypose errors of a checkpoint, per step of evaluation episodes",
        description="Run evaluation episodes twice: predicting from the expert's observations (teacher-forced) "
        "and in closed loop, and print per step how far each prediction is from the expert's keypose and how "
        "far the arms have drifted from the expert's path.",
        episodes=5,
        out_help="also write the per-step rows as JSON here",
    )
    dr.set_defaults(func=_drift)

    ho = _episode_diagnostic(
        sub,
        "handoff",
        help="success of a checkpoint when the expert plays the first k keyposes of each episode",
        description="Roll evaluation episodes out with the scripted expert playing the first k keyposes and the "
        "policy the rest, for each k of --expert-steps: success jumps at the keypose the policy cannot play.",
        episodes=20,
    )
    ho.add_argument(
        "--expert-steps", nargs="+", type=int, required=True, metavar="K", help="keyposes the expert plays, e.g. 0 4 8"
    )
    ho.set_defaults(func=_handoff)

    ro = _episode_diagnostic(
        sub,
        "roles",
        help="which arm takes which part: each arm's first keypose against the expert's, per task and configuration",
        description="For evaluation episodes, send each arm where the checkpoint's first keypose says and compare it "
        "with the expert's first keypose for that arm and for the other: an arm sent nearer the other's target does "
        "the other's part (e.g. plays the base roles in a reversed episode after base-heavy training).",
        episodes=10,
        max_steps=False,
    )
    ro.set_defaults(func=_roles)

    from biroad.bench import EXPERIMENTS

    be = sub.add_parser(
        "bench",
        help="run a named, resumable experiment and print the paper's tables",
        description="Experiments: " + "; ".join(f"{k}: {v.description}" for k, v in EXPERIMENTS.items()),
    )
    be.add_argument("name", choices=sorted(EXPERIMENTS), help="experiment")
    be.add_argument("--root", default="bench", help="results folder (default ./bench)")
    be.add_argument("--workers", type=int, default=2, help="simulator processes (default 2)")
    be.add_argument(
        "--jobs", type=int, default=1, help="trainings side by side, each with its share of the cores (default 1)"
    )
    be.add_argument("--steps", type=int, default=None, help="training steps (default: the experiment's)")
    be.add_argument("--episodes", type=int, default=None, help="evaluation episodes per task and configuration")
    be.add_argument("--tasks", nargs="+", default=None, help="restrict to these tasks")
    be.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=None,
        help="training seeds of every method and composition (default: the experiment's, 0); each number of the "
        "tables is then the mean over seeds, with intervals over seeds and episodes. Runs already trained are kept",
    )
    be.add_argument("--no-progress", action="store_true")
    be.set_defaults(func=_bench)

    tasks = sub.add_parser("tasks", help="list the registered task families")
    tasks.set_defaults(func=_tasks)

    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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
