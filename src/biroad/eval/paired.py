"""Paired differences between two methods evaluated on the same episodes: B − A with a paired bootstrap interval.

Two methods of one results file, one composition: their records are paired by task, role configuration,
evaluation episode (its seed) and training seed. The point estimate is B's metric minus A's (each the mean over the
training seeds both have); the interval resamples the training seeds and, within each task and configuration, the
episodes, *the same draws for both methods*, so the noise the two share (an episode both find hard, a seed's data
order) cancels in the difference. A difference whose interval excludes 0 is one the evaluation resolves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from biroad.eval.metrics import METRIC_NAMES, Interval, task_pair_metrics
from biroad.eval.results import Results
from biroad.roles import ROLE_CONFIGS


@dataclass(frozen=True)
class PairedDifference:
    """``b`` − ``a`` under ``composition`` for each metric (percentage points), with intervals."""

    a: str
    b: str
    composition: str
    diff: dict[str, float]
    ci: dict[str, Interval]
    n_seeds: int
    n_episodes: int  # paired episodes per method and training seed, all tasks and configurations


def _outcomes(results: Results, method: str, composition: str) -> dict[tuple[str, str, int], dict[int, bool]]:
    out: dict[tuple[str, str, int], dict[int, bool]] = {}
    for rec in results.records:
        if rec.method == method and rec.composition == composition:
            if not rec.episodes:
                raise ValueError(f"{method} at {composition}, {rec.task}/{rec.role_config}: no per-episode outcomes")
            out[(rec.task, rec.role_config, rec.train_seed)] = {
                int(e["seed"]): bool(e["success"]) for e in rec.episodes
            }
    if not out:
        raise ValueError(f"no records of {method!r} at {composition!r}; methods: {results.methods()}")
    return out


def paired_difference(
    results: Results,
    a: str,
    b: str,
    composition: str,
    *,
    confidence: float = 0.95,
    n_bootstrap: int = 2000,
    seed: int = 0,
) -> PairedDifference:
    """``b`` − ``a`` with a paired bootstrap interval (module docstring)."""
    oa, ob = _outcomes(results, a, composition), _outcomes(results, b, composition)
    seeds = sorted({s for _, _, s in oa} & {s for _, _, s in ob})
    tasks = [
        t for t in results.tasks() if all((t, c, s) in oa and (t, c, s) in ob for c in ROLE_CONFIGS for s in seeds)
    ]
    if not seeds or not tasks:
        raise ValueError(f"{a!r} and {b!r} share no task evaluated in both configurations at {composition!r}")
    # per (task, configuration): outcomes (S, E) of each method on the episodes both have for every seed
    cells = []
    for t in tasks:
        for c in ROLE_CONFIGS:
            common = sorted(set.intersection(*(set(oa[(t, c, s)]) & set(ob[(t, c, s)]) for s in seeds)))
            if not common:
                raise ValueError(f"{a!r} and {b!r} share no episode of {t}/{c} at {composition!r}")
            cells.append(
                (
                    np.array([[oa[(t, c, s)][e] for e in common] for s in seeds], dtype=np.float64),
                    np.array([[ob[(t, c, s)][e] for e in common] for s in seeds], dtype=np.float64),
                )
            )

    def metrics(rates: np.ndarray) -> dict[str, np.ndarray]:
        """``rates`` (..., T, 2) in percent -> each metric (...,), averaged over tasks."""
        per_task = task_pair_metrics(rates[..., 0], rates[..., 1])
        return {k: v.mean(axis=-1) for k, v in per_task.items()}

    def rates(which: int, seed_idx: np.ndarray | None, ep_idx: list[np.ndarray] | None) -> np.ndarray:
        """Success rates (R, S, T, 2) (R = 1 without resampling), averaged later over seeds."""
        out = []
        for i, cell in enumerate(cells):
            o = cell[which]  # (S, E)
            if seed_idx is not None:
                o = o[seed_idx]  # (R, S, E)
                o = np.take_along_axis(o, ep_idx[i][:, None, :].repeat(o.shape[1], axis=1), axis=2)
            else:
                o = o[None]
            out.append(100.0 * o.mean(axis=-1))  # (R, S)
        return np.stack(out, axis=-1).reshape(*out[0].shape, len(tasks), 2)

    ma = {k: v.mean(axis=-1)[0] for k, v in metrics(rates(0, None, None)).items()}
    mb = {k: v.mean(axis=-1)[0] for k, v in metrics(rates(1, None, None)).items()}
    diff = {k: float(mb[k] - ma[k]) for k in METRIC_NAMES}
    rng = np.random.default_rng(seed)
    s = len(seeds)
    seed_idx = rng.integers(0, s, size=(n_bootstrap, s))
    ep_idx = [rng.integers(0, cell[0].shape[1], size=(n_bootstrap, cell[0].shape[1])) for cell in cells]
    ba = {k: v.mean(axis=-1) for k, v in metrics(rates(0, seed_idx, ep_idx)).items()}
    bb = {k: v.mean(axis=-1) for k, v in metrics(rates(1, seed_idx, ep_idx)).items()}
    lo_q, hi_q = 50.0 * (1 - confidence), 50.0 * (1 + confidence)
    ci = {k: Interval(*(float(x) for x in np.percentile(bb[k] - ba[k], [lo_q, hi_q]))) for k in METRIC_NAMES}
    n_episodes = sum(cell[0].shape[1] for cell in cells)
    return PairedDifference(a, b, composition, diff, ci, n_seeds=s, n_episodes=n_episodes)


def paired_table(diffs: list[PairedDifference]) -> str:
    """Markdown: one row per difference, B − A in points with its interval, for Base, Rev., Mean, HM, Worst, Gap."""
    names = ("base", "rev", "mean", "hm", "worst", "gap")
    heads = ("Base", "Rev.", "Mean", "HM", "Worst", "Gap")
    lines = [
        "| Paired difference | Comp. | " + " | ".join(heads) + " |",
        "|---|---|" + "---|" * len(heads),
    ]
    for d in diffs:
        cells = " | ".join(f"{d.diff[n]:+.2f} [{d.ci[n].low:+.1f}, {d.ci[n].high:+.1f}]" for n in names)
        lines.append(f"| {d.b} − {d.a} | {d.composition.replace('_', ':')} | {cells} |")
    seeds = sorted({d.n_seeds for d in diffs})
    lines.append(
        f"\nPaired bootstrap over training seeds ({', '.join(map(str, seeds))}) and episodes (the same draws for both "
        "methods); 95% intervals; Gap: lower is better."
    )
    return "\n".join(lines)
