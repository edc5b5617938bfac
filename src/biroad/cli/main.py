"""The ``biroad`` command line: thin wrappers that parse arguments and call the library."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from biroad import __version__

# Subcommands whose work is planned but not in this release: each says where it comes from and exits
# non-zero instead of pretending to do something.
PLANNED: dict[str, str] = {
    "train": "the 3D flow-matching actor and the trainer",
    "eval": "the 3D flow-matching actor and the evaluator",
    "bench": "the 3D flow-matching actor and the first end-to-end benchmark",
}


def _planned(name: str) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        print(
            f"biroad {name}: not available in biroad {__version__} yet; it arrives with "
            f"{PLANNED[name]}. Nothing was run.",
            file=sys.stderr,
        )
        return 3

    return run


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
        workers=args.workers,
        splits=tuple(args.splits),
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


def _tasks(args: argparse.Namespace) -> int:
    from biroad.sim import get_task, list_tasks

    for name in list_tasks():
        cls = get_task(name)
        print(f"{name:<24} roles: {cls.roles[0]} / {cls.roles[1]:<10} instruction: {cls.instruction!r}")
    return 0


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
    col.add_argument("--splits", nargs="+", default=["train", "val"], choices=("train", "val"))
    col.add_argument("--no-progress", action="store_true", help="no progress bar")
    col.set_defaults(func=_collect)

    tasks = sub.add_parser("tasks", help="list the registered task families")
    tasks.set_defaults(func=_tasks)

    for name, what in PLANNED.items():
        p = sub.add_parser(name, help=f"(not yet available: {what})", add_help=False)
        p.set_defaults(func=_planned(name), accepts_any=True)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra and not getattr(args, "accepts_any", False):
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        return int(args.func(args))
    except (ValueError, KeyError, FileNotFoundError, FileExistsError, RuntimeError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e  # KeyError's str() adds quotes
        print(f"biroad {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
