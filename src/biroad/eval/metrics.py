"""Role-balanced metrics: Base, Rev., Mean, HM, Worst, Gap, with confidence intervals.

Definitions (the paper's supplementary "Evaluation Metrics"). For task ``i`` with success rates
``b_i`` (base-role configuration) and ``r_i`` (role-reversed configuration), in percent, over ``N``
tasks::

    Base  = 1/N Σ b_i                 Rev. = 1/N Σ r_i
    Mean  = 1/N Σ (b_i + r_i) / 2
    HM    = 1/N Σ 2 b_i r_i / (b_i + r_i)     (a task's HM is 0 where b_i + r_i = 0)
    Worst = 1/N Σ min(b_i, r_i)
    Gap   = 1/N Σ |b_i - r_i|

Uncertainty. With 50 episodes per configuration a success rate is uncertain by about ±14 points,
so when per-episode outcomes are given, ``role_metrics`` also returns 95% intervals:

* per task and configuration, the Wilson score interval of the success rate (episodes pooled over
  training seeds);
* for everything else (per-task Mean/HM/Worst/Gap and all aggregates), a percentile bootstrap that
  resamples training seeds (when there are several) and, within each, the episodes of every task and
  configuration. Resampling ``n`` episodes with ``k`` successes is drawn as ``Binomial(n, k/n)``,
  which is the same distribution and keeps the bootstrap vectorised.

With several training seeds, every point estimate is the mean over seeds of the per-seed metric (the
usual "mean over seeds" reporting).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from statistics import NormalDist
from typing import Any

import numpy as np

__all__ = [
    "METRIC_NAMES",
    "Interval",
    "RoleMetrics",
    "TaskMetrics",
    "role_metrics",
    "task_pair_metrics",
    "wilson_interval",
]

# The order of the paper's tables.
METRIC_NAMES: tuple[str, ...] = ("base", "rev", "mean", "hm", "worst", "gap")
METRIC_LABELS: dict[str, str] = {
    "base": "Base",
    "rev": "Rev.",
    "mean": "Mean",
    "hm": "HM",
    "worst": "Worst",
    "gap": "Gap",
}
# Higher is better for all but the gap.
HIGHER_IS_BETTER: dict[str, bool] = {name: name != "gap" for name in METRIC_NAMES}


@dataclass(frozen=True)
class Interval:
    """A confidence interval in percentage points."""

    low: float
    high: float

    def __str__(self) -> str:
        return f"[{self.low:.1f}, {self.high:.1f}]"


@dataclass(frozen=True)
class _Metrics:
    """The six numbers of the paper's tables, in percent."""

    base: float
    rev: float
    mean: float
    hm: float
    worst: float
    gap: float

    def value(self, name: str) -> float:
        """The number named ``name`` (one of ``METRIC_NAMES``)."""
        if name not in METRIC_NAMES:
            raise KeyError(f"unknown metric {name!r}; known: {', '.join(METRIC_NAMES)}")
        return float(getattr(self, name))


@dataclass(frozen=True)
class TaskMetrics(_Metrics):
    """The six numbers for one task. ``ci`` is empty without per-episode outcomes."""

    n_base: int | None = None  # evaluation episodes, summed over training seeds (None: rates given)
    n_rev: int | None = None
    ci: Mapping[str, Interval] = field(default_factory=dict)


@dataclass(frozen=True)
class RoleMetrics(_Metrics):
    """Task-averaged role-balanced metrics (percent), the per-task numbers and their intervals."""

    per_task: Mapping[str, TaskMetrics] = field(default_factory=dict)
    ci: Mapping[str, Interval] = field(default_factory=dict)  # empty without outcomes
    n_seeds: int = 1
    confidence: float = 0.95

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return asdict(self)

    def __str__(self) -> str:
        parts = [f"{METRIC_LABELS[n]} {self.value(n):.2f}" for n in METRIC_NAMES]
        return f"RoleMetrics({', '.join(parts)}; {len(self.per_task)} tasks)"


def task_pair_metrics(base: np.ndarray | float, rev: np.ndarray | float) -> dict[str, np.ndarray]:
    """The six per-task numbers for success rates ``base``, ``rev`` (percent; arrays broadcast)."""
    b = np.asarray(base, dtype=np.float64)
    r = np.asarray(rev, dtype=np.float64)
    total = b + r
    with np.errstate(invalid="ignore", divide="ignore"):
        hm = np.where(total > 0, 2.0 * b * r / np.where(total > 0, total, 1.0), 0.0)
    return {
        "base": b,
        "rev": r,
        "mean": total / 2.0,
        "hm": hm,
        "worst": np.minimum(b, r),
        "gap": np.abs(b - r),
    }


def wilson_interval(successes: int, n: int, *, confidence: float = 0.95) -> Interval:
    """Wilson score interval for a binomial proportion, in percent."""
    if n <= 0:
        raise ValueError(f"wilson_interval needs n >= 1 episodes, got n={n}")
    if not 0 <= successes <= n:
        raise ValueError(f"wilson_interval needs 0 <= successes <= n, got {successes} of {n}")
    z = NormalDist().inv_cdf(0.5 + confidence / 2.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return Interval(100.0 * low, 100.0 * high)


# --------------------------------------------------------------------------------------------------
# Input parsing


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _as_outcomes(v: Any, where: str) -> list[np.ndarray]:
    """Parse one configuration's outcomes into a list (one per training seed) of 0/1 arrays."""
    if isinstance(v, np.ndarray):
        seqs = [v] if v.ndim == 1 else list(v) if v.ndim == 2 else None
        if seqs is None:
            raise ValueError(f"{where}: expected 1-D or 2-D outcomes, got an array of shape {v.shape}")
    elif isinstance(v, Sequence) and not isinstance(v, (str, bytes)):
        if len(v) == 0:
            raise ValueError(f"{where}: no episode outcomes given")
        nested = [isinstance(e, (Sequence, np.ndarray)) and not isinstance(e, (str, bytes)) for e in v]
        if all(nested):
            seqs = list(v)
        elif not any(nested):
            seqs = [v]
        else:
            raise ValueError(f"{where}: mixes episode outcomes and per-seed lists")
    else:
        raise TypeError(
            f"{where}: expected a success rate in percent or a sequence of per-episode outcomes "
            f"(bools or 0/1), got {type(v).__name__}"
        )
    out = []
    for s, seq in enumerate(seqs):
        arr = np.asarray(seq)
        if arr.ndim != 1 or arr.size == 0:
            raise ValueError(f"{where}, training seed {s}: expected a non-empty 1-D list of outcomes")
        if arr.dtype == bool:
            arr = arr.astype(np.int64)
        elif not np.isin(arr, (0, 1)).all():
            raise ValueError(
                f"{where}, training seed {s}: episode outcomes must be bools or 0/1, got values "
                f"{sorted(set(np.unique(arr).tolist()))[:5]}"
            )
        out.append(arr.astype(np.int64))
    return out


def _check_pair(task: str, pair: Any) -> tuple[Any, Any]:
    if not isinstance(pair, (Sequence, np.ndarray)) or isinstance(pair, (str, bytes)) or len(pair) != 2:
        raise ValueError(
            f"task {task!r}: expected a pair (base, reversed), got {pair!r:.80}; e.g. "
            f"{{'handover': (100, 84)}} in percent, or two lists of per-episode outcomes"
        )
    return pair[0], pair[1]


# --------------------------------------------------------------------------------------------------


def role_metrics(
    per_task: Mapping[str, tuple[Any, Any]],
    *,
    confidence: float = 0.95,
    n_bootstrap: int = 2000,
    seed: int = 0,
) -> RoleMetrics:
    """Role-balanced metrics over tasks.

    Args:
        per_task: maps a task name to ``(base, reversed)``. Each side is either a success rate in
            percent, or per-episode outcomes (bools or 0/1): a 1-D sequence for one trained model,
            or a sequence of such sequences, one per training seed (the same number of seeds for
            every task and configuration). Give all tasks the same kind.
        confidence: level of the intervals (outcomes only).
        n_bootstrap: bootstrap resamples for the intervals (outcomes only).
        seed: seed of the bootstrap, so the same inputs give the same intervals.

    Returns:
        ``RoleMetrics`` with ``base, rev, mean, hm, worst, gap`` (task averages, percent),
        ``per_task`` and, for outcomes, ``ci`` (aggregates) and ``per_task[t].ci``.
    """
    if not isinstance(per_task, Mapping) or len(per_task) == 0:
        raise ValueError("role_metrics needs a non-empty mapping {task: (base, reversed)}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    pairs = {str(t): _check_pair(str(t), p) for t, p in per_task.items()}
    kinds = {_is_number(b) and _is_number(r) for b, r in pairs.values()}
    if kinds == {True}:
        return _from_rates(pairs, confidence)
    for task, (b, r) in pairs.items():
        if _is_number(b) or _is_number(r):
            raise ValueError(
                f"task {task!r}: give either success rates for every task or per-episode outcomes "
                "for every task, not a mix"
            )
    return _from_outcomes(pairs, confidence=confidence, n_bootstrap=n_bootstrap, seed=seed)


def _from_rates(pairs: Mapping[str, tuple[Any, Any]], confidence: float) -> RoleMetrics:
    per_task = {}
    for task, (b, r) in pairs.items():
        for name, v in (("base", b), ("reversed", r)):
            if not (math.isfinite(float(v)) and 0.0 <= float(v) <= 100.0):
                raise ValueError(
                    f"task {task!r}, {name}: a success rate must be a percentage in [0, 100], got "
                    f"{v!r} (a fraction in [0, 1] must be multiplied by 100)"
                )
        m = task_pair_metrics(float(b), float(r))
        per_task[task] = TaskMetrics(**{k: float(v) for k, v in m.items()})
    agg = {n: float(np.mean([getattr(tm, n) for tm in per_task.values()])) for n in METRIC_NAMES}
    return RoleMetrics(**agg, per_task=per_task, confidence=confidence)


def _from_outcomes(
    pairs: Mapping[str, tuple[Any, Any]], *, confidence: float, n_bootstrap: int, seed: int
) -> RoleMetrics:
    if n_bootstrap < 100:
        raise ValueError(f"n_bootstrap must be at least 100 for a usable interval, got {n_bootstrap}")
    tasks = list(pairs)
    parsed = {
        t: (_as_outcomes(b, f"task {t!r}, base"), _as_outcomes(r, f"task {t!r}, reversed"))
        for t, (b, r) in pairs.items()
    }
    n_seeds = {len(side) for sides in parsed.values() for side in sides}
    if len(n_seeds) != 1:
        raise ValueError(
            "every task and configuration needs outcomes for the same number of training seeds; "
            f"got {sorted(n_seeds)} seeds"
        )
    n_s = n_seeds.pop()
    # (S, T, 2): successes and episode counts per training seed, task and configuration
    k = np.array([[[parsed[t][c][s].sum() for c in (0, 1)] for t in tasks] for s in range(n_s)])
    n = np.array([[[parsed[t][c][s].size for c in (0, 1)] for t in tasks] for s in range(n_s)])
    rates = 100.0 * k / n
    per_seed = task_pair_metrics(rates[..., 0], rates[..., 1])  # each (S, T)
    point = {name: v.mean(axis=0) for name, v in per_seed.items()}  # each (T,)

    rng = np.random.default_rng(seed)
    seed_idx = rng.integers(0, n_s, size=(n_bootstrap, n_s)) if n_s > 1 else np.zeros((n_bootstrap, 1), dtype=np.int64)
    boot_n = n[seed_idx]  # (B, S, T, 2)
    boot_rates = 100.0 * rng.binomial(boot_n, k[seed_idx] / n[seed_idx]) / boot_n
    boot = task_pair_metrics(boot_rates[..., 0], boot_rates[..., 1])  # each (B, S, T)
    boot_task = {name: v.mean(axis=1) for name, v in boot.items()}  # each (B, T)
    lo_q, hi_q = 50.0 * (1 - confidence), 50.0 * (1 + confidence)

    def interval(samples: np.ndarray) -> Interval:
        lo, hi = np.percentile(samples, [lo_q, hi_q])
        return Interval(float(lo), float(hi))

    per_task = {}
    for i, t in enumerate(tasks):
        ci = {
            "base": wilson_interval(int(k[:, i, 0].sum()), int(n[:, i, 0].sum()), confidence=confidence),
            "rev": wilson_interval(int(k[:, i, 1].sum()), int(n[:, i, 1].sum()), confidence=confidence),
        }
        for name in METRIC_NAMES[2:]:
            ci[name] = interval(boot_task[name][:, i])
        per_task[t] = TaskMetrics(
            **{name: float(point[name][i]) for name in METRIC_NAMES},
            n_base=int(n[:, i, 0].sum()),
            n_rev=int(n[:, i, 1].sum()),
            ci=ci,
        )
    agg = {name: float(point[name].mean()) for name in METRIC_NAMES}
    agg_ci = {name: interval(boot_task[name].mean(axis=1)) for name in METRIC_NAMES}
    return RoleMetrics(**agg, per_task=per_task, ci=agg_ci, n_seeds=n_s, confidence=confidence)
