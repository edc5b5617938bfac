"""Ship the trained models of a ``biroad bench`` experiment as biroad's pretrained checkpoints.

    python scripts/ship_pretrained.py --bench R --experiment main-flow --commit COMMIT

copies each run's best checkpoint (``R/main-flow/runs/<name>``) into ``src/biroad/pretrained/<name>`` and records it
in the manifest: the experiment, the pool's settings, the commit the runs were trained on, steps, seed, the best
checkpoint's validation figures, the full run's evaluation (per family and configuration: successes and episodes,
and the outcome of every episode, which ``biroad bench quick`` compares against) and the files' sha256. Whoever
changes an architecture regenerates the set: remove ``src/biroad/pretrained``, rerun
the experiment on the new code, run this script, commit the folder.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

from biroad.data import open_dataset
from biroad.eval.results import Results
from biroad.policies.pretrained import pretrained_dir, write_pretrained


def full_run_numbers(results: Results) -> tuple[dict[str, dict[str, list[int]]], dict[str, dict[str, str]]]:
    """Per family and configuration ``[successes, episodes]`` of a run's evaluation, and the outcomes episode by
    episode in the evaluation seeds' order (``"1"`` a success), which ``biroad bench quick`` compares against."""
    counts: dict[str, dict[str, list[int]]] = defaultdict(dict)
    outcomes: dict[str, dict[str, str]] = defaultdict(dict)
    for rec in results.records:
        got = rec.outcomes or []
        counts[rec.task][rec.role_config] = [int(sum(got)), len(got)]
        outcomes[rec.task][rec.role_config] = "".join("1" if o else "0" for o in got)
    return dict(counts), dict(outcomes)


def run_commits(given: list[str], runs: list[str], error) -> dict[str, str]:
    """Each run's commit from ``--commit``: one for all, or ``RUN=COMMIT`` for every run."""
    if len(given) == 1 and "=" not in given[0]:
        return dict.fromkeys(runs, given[0])
    pairs = dict(item.split("=", 1) for item in given if "=" in item)
    if len(pairs) != len(given) or set(pairs) != set(runs):
        error(f"--commit: give one commit, or RUN=COMMIT for each of {', '.join(runs)} (got {' '.join(given)})")
    return pairs


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bench", required=True, help="the bench root (biroad bench --root)")
    p.add_argument("--experiment", default="main-flow")
    p.add_argument(
        "--commit",
        required=True,
        nargs="+",
        metavar="[RUN=]COMMIT",
        help="the commit whose code trained and evaluated the runs, or one per run as RUN=COMMIT (a run trained "
        "over several sessions may name each, e.g. 3dfa-50_50='f283a1c, resumed on a86cd15')",
    )
    p.add_argument("--runs", nargs="*", default=None, help="run names to ship (default: every run without -seed)")
    p.add_argument("--out", default=None, help="default: the package's pretrained folder")
    args = p.parse_args()
    folder = Path(args.bench) / args.experiment
    runs = args.runs or sorted(d.name for d in (folder / "runs").iterdir() if "-seed" not in d.name)
    commits = run_commits(args.commit, runs, p.error)
    store = open_dataset(folder / "data" / "train.zarr", check_values=False)
    pool = {"experiment": args.experiment, "train_store": store.settings.to_json(), "rows": store.num_rows,
            "episodes": store.num_episodes}  # fmt: skip
    for name in runs:
        run = folder / "runs" / name
        best = json.loads((run / "best.json").read_text())
        meta = json.loads((run / best["path"] / "meta.json").read_text())
        results = Results.load(folder / "eval" / name / "results.json")
        counts, outcomes = full_run_numbers(results)
        record = {
            "method": meta.get("method"),
            "experiment": args.experiment,
            "composition": meta["train_config"]["composition"],
            "seed": meta["train_config"]["seed"],
            "preset": meta["train_config"]["preset"],
            "steps": meta["step"],
            "commit": commits[name],
            "pool": pool,
            "validation": meta.get("metrics", {}),
            "full_run": counts,
            "full_run_outcomes": outcomes,
        }
        out = write_pretrained(run, name, record, root=args.out)
        size = sum(f.stat().st_size for f in out.iterdir()) / 1e6
        print(f"shipped {name} ({record['method']}, {record['composition']}, step {record['steps']}): {size:.1f} MB")
    print(f"manifest: {Path(args.out or pretrained_dir()) / 'manifest.json'}")


if __name__ == "__main__":
    main()
