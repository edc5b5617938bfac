"""Paired differences between two methods evaluated on the same episodes: B − A with a paired bootstrap interval.

Two methods of one results file, one composition: their records are paired by task, role configuration,
evaluation episode (its seed) and training seed. The point estimate is B's metric minus A's (each the mean over the
training seeds both have); the interval resamples the training seeds and, within each task and configuration, the
episodes, *the same draws for both methods*, so the noise the two share (an episode both find hard, a seed's data
order) cancels in the difference. A difference whose interval excludes 0 is one the evaluation resolves.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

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


Term = tuple[float, str, str]  # (weight, method, composition)


@dataclass(frozen=True)
class Contrast:
    """``Σ weight · metric(method, composition)`` over ``terms`` for each metric (percentage points), with paired
    bootstrap intervals: B − A is ``((1, B, c), (-1, A, c))``; a difference of differences has four terms."""

    terms: tuple[Term, ...]
    value: dict[str, float]
    ci: dict[str, Interval]
    n_seeds: int
    n_episodes: int  # paired episodes per term and training seed, all tasks and configurations


def contrast(
    results: Results,
    terms: Sequence[Term],
    *,
    confidence: float = 0.95,
    n_bootstrap: int = 2000,
    seed: int = 0,
) -> Contrast:
    """A weighted sum of several methods' metrics (each under its composition) with a paired bootstrap interval.

    Every term is paired with every other on the training seeds all of them have and, per task and configuration,
    the evaluation episodes all of them have; the tasks are those every term has in both configurations. The
    bootstrap draws the same seeds and episodes for every term (module docstring)."""
    terms = tuple((float(w), m, c) for w, m, c in terms)
    if not terms:
        raise ValueError("a contrast needs at least one (weight, method, composition) term")
    outcomes = [_outcomes(results, m, c) for _, m, c in terms]
    seeds = sorted(set.intersection(*({s for _, _, s in o} for o in outcomes)))
    tasks = [t for t in results.tasks() if all((t, c, s) in o for o in outcomes for c in ROLE_CONFIGS for s in seeds)]
    names = " and ".join(sorted({f"{m!r} at {c!r}" for _, m, c in terms}))
    if not seeds or not tasks:
        raise ValueError(f"{names} share no task evaluated in both configurations for a common training seed")
    # per (task, configuration): outcomes (S, E) of each term on the episodes all of them have for every seed
    cells = []
    for t in tasks:
        for c in ROLE_CONFIGS:
            common = sorted(set.intersection(*(set(o[(t, c, s)]) for o in outcomes for s in seeds)))
            if not common:
                raise ValueError(f"{names} share no evaluation episode of {t}/{c}")
            cells.append(
                [np.array([[o[(t, c, s)][e] for e in common] for s in seeds], dtype=np.float64) for o in outcomes]
            )

    def metrics(rates: np.ndarray) -> dict[str, np.ndarray]:
        """``rates`` (R, S, T, 2) in percent -> each metric (R,): per seed averaged over tasks, then over seeds."""
        per_task = task_pair_metrics(rates[..., 0], rates[..., 1])
        return {k: v.mean(axis=-1).mean(axis=-1) for k, v in per_task.items()}

    def rates(which: int, seed_idx: np.ndarray | None, ep_idx: list[np.ndarray] | None) -> np.ndarray:
        """Success rates (R, S, T, 2) of term ``which`` (R = 1 without resampling)."""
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

    def combined(seed_idx: np.ndarray | None, ep_idx: list[np.ndarray] | None) -> dict[str, np.ndarray]:
        per_term = [metrics(rates(i, seed_idx, ep_idx)) for i in range(len(terms))]
        return {k: sum(w * m[k] for (w, _, _), m in zip(terms, per_term, strict=True)) for k in METRIC_NAMES}

    value = {k: float(v[0]) for k, v in combined(None, None).items()}
    rng = np.random.default_rng(seed)
    s = len(seeds)
    seed_idx = rng.integers(0, s, size=(n_bootstrap, s))
    ep_idx = [rng.integers(0, cell[0].shape[1], size=(n_bootstrap, cell[0].shape[1])) for cell in cells]
    boot = combined(seed_idx, ep_idx)
    lo_q, hi_q = 50.0 * (1 - confidence), 50.0 * (1 + confidence)
    ci = {k: Interval(*(float(x) for x in np.percentile(boot[k], [lo_q, hi_q]))) for k in METRIC_NAMES}
    n_episodes = sum(cell[0].shape[1] for cell in cells)
    return Contrast(terms, value, ci, n_seeds=s, n_episodes=n_episodes)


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
    d = contrast(
        results,
        ((1.0, b, composition), (-1.0, a, composition)),
        confidence=confidence,
        n_bootstrap=n_bootstrap,
        seed=seed,
    )
    return PairedDifference(a, b, composition, d.value, d.ci, n_seeds=d.n_seeds, n_episodes=d.n_episodes)


def base_pairs(methods: Sequence[str]) -> list[tuple[str, str]]:
    """``(base, method)`` for every method labelled ``"<base> + <what it adds>"`` whose base is among ``methods``
    (``"3DFA + BiRoAD (late)"`` against ``"3DFA"``): the comparisons an experiment's tables are read for."""
    have = set(methods)
    return [(m.split(" + ")[0], m) for m in methods if " + " in m and m.split(" + ")[0] in have]


def paired_differences(
    results: Results, pairs: Sequence[tuple[str, str]], *, strict: bool = False, **kwargs: Any
) -> list[PairedDifference]:
    """``paired_difference`` of each ``(a, b)`` of ``pairs`` in their order, under each composition both have (the
    results' order); a pair with none is skipped, or with ``strict`` a ValueError that names the methods there are.
    Records without per-episode outcomes are a ValueError."""
    out: list[PairedDifference] = []
    for a, b in pairs:
        comps = [c for c in results.compositions() if results.has(a, c) and results.has(b, c)]
        if strict and not comps:
            raise ValueError(f"no composition has both {a!r} and {b!r}; methods: {results.methods()}")
        out += [paired_difference(results, a, b, c, **kwargs) for c in comps]
    return out


def paired_against_bases(results: Results, **kwargs: Any) -> list[PairedDifference]:
    """``paired_differences`` of every ``base_pairs`` pair of ``results``."""
    return paired_differences(results, base_pairs(results.methods()), **kwargs)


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
