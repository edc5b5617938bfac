"""The results file: evaluation outcomes per method × composition × task × configuration.

Schema (JSON, ``schema_version`` 1)::

    {
      "format": "biroad-results",
      "schema_version": 1,
      "biroad_version": "0.1.0",            # the package that wrote the file
      "methods": ["3DFA", "3DFA + BiRoAD"],  # optional: display order (default: first appearance)
      "tasks": ["handover", ...],            # optional: display order (default: first appearance)
      "records": [
        {
          "method": "3DFA + BiRoAD",         # free text; data-level baselines are methods too
          "composition": "95_5",             # training composition, "A_B" = A base : B reversed
          "task": "handover",
          "role_config": "base",             # "base" or "reversed"
          "train_seed": 0,                   # optional, default 0: the seed of the trained model
          "success_rate": 96.0,              # percent; required unless "episodes" is given
          "episodes": [                      # optional: per-episode outcomes (gives intervals)
            {"seed": 1000, "success": true}, ...
          ],
          "meta": {}                         # optional: anything else (checkpoint, steps, ...)
        }
      ]
    }

One record per (method, composition, task, role_config, train_seed); a duplicate is refused. When
``episodes`` is given, ``success_rate`` may be omitted; if both are given they must agree. Episode
records may carry more fields (steps, failure reason, seconds); they are kept as they are.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from biroad._io import atomic_write_text
from biroad.eval.metrics import METRIC_NAMES, RoleMetrics, TaskMetrics, role_metrics
from biroad.roles import BASE, REVERSED, ROLE_CONFIGS

__all__ = [
    "RESULTS_FORMAT",
    "RESULTS_SCHEMA_VERSION",
    "Record",
    "Results",
    "composition_label",
    "parse_seed_selection",
    "split_seed_selection",
    "task_label",
]

RESULTS_FORMAT = "biroad-results"
RESULTS_SCHEMA_VERSION = 1
_RECORD_KEYS = {
    "method",
    "composition",
    "task",
    "role_config",
    "train_seed",
    "success_rate",
    "episodes",
    "meta",
}


_SEED_SELECTION = re.compile(r"(?P<file>.+)@(?P<seeds>\d+(?:,\d+)*)")


def parse_seed_selection(text: str) -> tuple[str, tuple[int, ...] | None]:
    """``"FILE@SEEDS"`` -> ``("FILE", seeds)`` by its form alone (no file is looked at: also for a link written
    relative to a page); ``(text, None)`` without a selection."""
    m = _SEED_SELECTION.fullmatch(text)
    if m is None:
        return text, None
    return m["file"], tuple(dict.fromkeys(int(s) for s in m["seeds"].split(",")))


def split_seed_selection(path: str | Path) -> tuple[Path, tuple[int, ...] | None]:
    """``FILE@SEEDS`` -> ``(FILE, seeds)``: a results file given with the training seeds to read from it,
    ``runs.json@0`` or ``runs.json@0,2`` (to set one seed of a file beside another file that holds the others).
    A path without a selection, or one that names an existing file as it is, gives ``(path, None)``."""
    path = Path(path)
    file, seeds = parse_seed_selection(str(path))
    return (path, None) if seeds is None or path.is_file() else (Path(file), seeds)


def composition_label(composition: str) -> str:
    """``"95_5"`` -> ``"95:5"``; other names are shown as they are."""
    return composition.replace("_", ":") if re.fullmatch(r"\d+_\d+", composition) else composition


def pool_simd(bench: Mapping[str, Any]) -> str | None:
    """numpy's SIMD level of the machine that last collected into a record's training pool (``meta.bench.platform``,
    ``biroad._code.platform_info``); None where the record predates it."""
    return ((bench.get("platform") or {}).get("pool") or [{}])[-1].get("simd")


def task_label(task: str) -> str:
    """``"put_item_in_drawer"`` -> ``"Put item in drawer"`` (the paper's column names)."""
    words = task.replace("_", " ").strip()
    return words[:1].upper() + words[1:]


@dataclass(frozen=True)
class Record:
    """One (method, composition, task, configuration, training seed) evaluation."""

    method: str
    composition: str
    task: str
    role_config: str
    train_seed: int = 0
    success_rate: float | None = None  # percent; derived from ``episodes`` when those are given
    episodes: tuple[Mapping[str, Any], ...] | None = None
    meta: Mapping[str, Any] = field(default_factory=dict)

    @property
    def key(self) -> tuple[str, str, str, str, int]:
        return (self.method, self.composition, self.task, self.role_config, self.train_seed)

    @property
    def outcomes(self) -> list[bool] | None:
        return None if self.episodes is None else [bool(e["success"]) for e in self.episodes]

    @property
    def rate(self) -> float:
        """Success rate in percent."""
        if self.episodes is not None:
            return 100.0 * sum(self.outcomes) / len(self.episodes)
        assert self.success_rate is not None
        return self.success_rate

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "method": self.method,
            "composition": self.composition,
            "task": self.task,
            "role_config": self.role_config,
            "train_seed": self.train_seed,
            "success_rate": self.rate,
        }
        if self.episodes is not None:
            out["episodes"] = [dict(e) for e in self.episodes]
        if self.meta:
            out["meta"] = dict(self.meta)
        return out


def _make_record(raw: Any, where: str) -> Record:
    if not isinstance(raw, Mapping):
        raise ValueError(f"{where}: expected an object, got {type(raw).__name__}")
    unknown = set(raw) - _RECORD_KEYS
    if unknown:
        raise ValueError(f"{where}: unknown keys {sorted(unknown)}; allowed: {sorted(_RECORD_KEYS)}")
    for key in ("method", "composition", "task", "role_config"):
        if not isinstance(raw.get(key), str) or not raw[key]:
            raise ValueError(f"{where}: {key!r} must be a non-empty string, got {raw.get(key)!r}")
    if raw["role_config"] not in ROLE_CONFIGS:
        raise ValueError(f"{where}: role_config must be one of {ROLE_CONFIGS}, got {raw['role_config']!r}")
    train_seed = raw.get("train_seed", 0)
    if not isinstance(train_seed, int) or isinstance(train_seed, bool):
        raise ValueError(f"{where}: train_seed must be an int, got {train_seed!r}")
    rate = raw.get("success_rate")
    if rate is not None:
        if (
            isinstance(rate, bool)
            or not isinstance(rate, (int, float))
            or not (math.isfinite(rate) and 0 <= rate <= 100)
        ):
            raise ValueError(f"{where}: success_rate must be a percentage in [0, 100], got {rate!r}")
        rate = float(rate)
    episodes = raw.get("episodes")
    if episodes is not None:
        if not isinstance(episodes, Sequence) or isinstance(episodes, str) or not episodes:
            raise ValueError(f"{where}: episodes must be a non-empty list of {{'success': bool}}")
        for j, ep in enumerate(episodes):
            if not isinstance(ep, Mapping) or not isinstance(ep.get("success"), bool):
                raise ValueError(f"{where}, episode {j}: expected an object with a boolean 'success', got {ep!r:.80}")
        episodes = tuple(dict(ep) for ep in episodes)
        derived = 100.0 * sum(ep["success"] for ep in episodes) / len(episodes)
        if rate is not None and abs(rate - derived) > 1e-6:
            raise ValueError(
                f"{where}: success_rate {rate} disagrees with its {len(episodes)} episodes "
                f"({derived:.4f}%); drop success_rate or fix the episodes"
            )
    elif rate is None:
        raise ValueError(f"{where}: give success_rate (percent) or episodes")
    meta = raw.get("meta", {})
    if not isinstance(meta, Mapping):
        raise ValueError(f"{where}: meta must be an object, got {type(meta).__name__}")
    return Record(
        method=raw["method"],
        composition=raw["composition"],
        task=raw["task"],
        role_config=raw["role_config"],
        train_seed=train_seed,
        success_rate=rate,
        episodes=episodes,
        meta=dict(meta),
    )


class Results:
    """An ordered collection of evaluation records, with the metrics of each method × composition."""

    def __init__(
        self,
        records: Iterable[Record] = (),
        *,
        methods: Sequence[str] | None = None,
        tasks: Sequence[str] | None = None,
    ) -> None:
        self._records: dict[tuple[str, str, str, str, int], Record] = {}
        self._metrics_cache: dict[tuple[Any, ...], RoleMetrics] = {}
        self._method_order = list(methods or [])
        self._task_order = list(tasks or [])
        for rec in records:
            self._insert(rec, where=f"record {rec.key}")

    # -- building ----------------------------------------------------------------------------------

    def _insert(self, rec: Record, where: str) -> None:
        if rec.key in self._records:
            m, c, t, r, s = rec.key
            raise ValueError(
                f"{where}: duplicate record for method={m!r}, composition={c!r}, task={t!r}, "
                f"role_config={r!r}, train_seed={s}"
            )
        self._records[rec.key] = rec
        self._metrics_cache.clear()

    def add(
        self,
        method: str,
        composition: str,
        task: str,
        role_config: str,
        *,
        success_rate: float | None = None,
        episodes: Sequence[Mapping[str, Any]] | None = None,
        outcomes: Sequence[bool] | None = None,
        train_seed: int = 0,
        meta: Mapping[str, Any] | None = None,
    ) -> Record:
        """Add one record. ``outcomes`` is a shorthand for ``episodes=[{"success": o}, ...]``."""
        if outcomes is not None:
            if episodes is not None:
                raise ValueError("give either episodes or outcomes, not both")
            episodes = [{"success": bool(o)} for o in outcomes]
        raw: dict[str, Any] = {
            "method": method,
            "composition": composition,
            "task": task,
            "role_config": role_config,
            "train_seed": train_seed,
        }
        if success_rate is not None:
            raw["success_rate"] = success_rate
        if episodes is not None:
            raw["episodes"] = list(episodes)
        if meta:
            raw["meta"] = dict(meta)
        rec = _make_record(raw, where="Results.add")
        self._insert(rec, where="Results.add")
        return rec

    # -- reading -----------------------------------------------------------------------------------

    @property
    def records(self) -> list[Record]:
        return list(self._records.values())

    def __len__(self) -> int:
        return len(self._records)

    @staticmethod
    def _ordered(preferred: Sequence[str], seen: Iterable[str]) -> list[str]:
        seen = list(dict.fromkeys(seen))
        return [x for x in preferred if x in seen] + [x for x in seen if x not in preferred]

    def methods(self) -> list[str]:
        return self._ordered(self._method_order, (r.method for r in self._records.values()))

    def tasks(self) -> list[str]:
        return self._ordered(self._task_order, (r.task for r in self._records.values()))

    def compositions(self) -> list[str]:
        return list(dict.fromkeys(r.composition for r in self._records.values()))

    def has(self, method: str, composition: str) -> bool:
        return any(r.method == method and r.composition == composition for r in self.records)

    def metrics(self, method: str, composition: str, **kwargs: Any) -> RoleMetrics:
        """Role-balanced metrics of one method under one training composition.

        With per-episode outcomes everywhere, intervals are included; keyword arguments go to
        ``role_metrics`` (``confidence``, ``n_bootstrap``, ``seed``). Results are cached until the
        next ``add``.
        """
        cache_key = (method, composition, *sorted(kwargs.items()))
        if cache_key not in self._metrics_cache:
            self._metrics_cache[cache_key] = self._compute_metrics(method, composition, **kwargs)
        return self._metrics_cache[cache_key]

    def _compute_metrics(self, method: str, composition: str, **kwargs: Any) -> RoleMetrics:
        group = [r for r in self.records if r.method == method and r.composition == composition]
        if not group:
            raise KeyError(
                f"no records for method={method!r}, composition={composition!r}; have methods "
                f"{self.methods()} and compositions {self.compositions()}"
            )
        seeds = sorted({r.train_seed for r in group})
        tasks = self._ordered(self._task_order, (r.task for r in group))
        cells: dict[tuple[str, str, int], Record] = {(r.task, r.role_config, r.train_seed): r for r in group}
        missing = [f"{t}/{c}/seed {s}" for t in tasks for c in ROLE_CONFIGS for s in seeds if (t, c, s) not in cells]
        if missing:
            raise ValueError(
                f"method={method!r}, composition={composition!r} lacks records for "
                f"{', '.join(missing[:6])}{' ...' if len(missing) > 6 else ''}: every task needs "
                "both configurations for every training seed"
            )
        if all(r.episodes is not None for r in group):
            per_task = {t: tuple([cells[(t, c, s)].outcomes for s in seeds] for c in ROLE_CONFIGS) for t in tasks}
            return role_metrics(per_task, **kwargs)
        per_seed = [
            role_metrics({t: (cells[(t, BASE, s)].rate, cells[(t, REVERSED, s)].rate) for t in tasks}) for s in seeds
        ]
        return per_seed[0] if len(per_seed) == 1 else _average(per_seed)

    # -- files -------------------------------------------------------------------------------------

    def to_json(self) -> dict[str, Any]:
        from biroad import __version__

        return {
            "format": RESULTS_FORMAT,
            "schema_version": RESULTS_SCHEMA_VERSION,
            "biroad_version": __version__,
            "methods": self.methods(),
            "tasks": self.tasks(),
            "records": [r.to_json() for r in self.records],
        }

    def save(self, path: str | Path, *, overwrite: bool = False) -> Path:
        """Write the file atomically. An existing file is kept unless ``overwrite=True``."""
        return atomic_write_text(path, json.dumps(self.to_json(), indent=1) + "\n", overwrite=overwrite)

    @classmethod
    def from_json(cls, data: Any, *, source: str = "results") -> Results:
        if not isinstance(data, Mapping):
            raise ValueError(f"{source}: expected a JSON object, got {type(data).__name__}")
        if data.get("format") != RESULTS_FORMAT:
            raise ValueError(
                f"{source}: not a biroad results file (format={data.get('format')!r}, expected {RESULTS_FORMAT!r})"
            )
        version = data.get("schema_version")
        if version != RESULTS_SCHEMA_VERSION:
            raise ValueError(
                f"{source}: results schema version {version!r}, this biroad reads version "
                f"{RESULTS_SCHEMA_VERSION}; use the biroad release that wrote it "
                f"({data.get('biroad_version', 'unknown')}) or convert the file"
            )
        raw_records = data.get("records")
        if not isinstance(raw_records, list):
            raise ValueError(f"{source}: 'records' must be a list")
        out = cls(methods=data.get("methods") or (), tasks=data.get("tasks") or ())
        for i, raw in enumerate(raw_records):
            out._insert(_make_record(raw, f"{source}, record {i}"), where=f"{source}, record {i}")
        return out

    def tagged(self, tag: str) -> Results:
        """A copy whose methods are labelled ``"<method> [<tag>]"`` (the records otherwise as they are)."""
        if not tag.strip():
            raise ValueError("a tag must say something (e.g. '12,000 steps'), got an empty one")
        label = {m: f"{m} [{tag}]" for m in self.methods()}
        return Results(
            (dataclasses.replace(r, method=label[r.method]) for r in self.records),
            methods=list(label.values()),
            tasks=self.tasks(),
        )

    def of_seeds(self, seeds: Iterable[int], *, source: str = "results") -> Results:
        """A copy with only the records of these training seeds; a seed with no record is refused, naming the
        seeds there are."""
        seeds = tuple(seeds)
        held = sorted({r.train_seed for r in self.records})
        absent = [s for s in seeds if s not in held]
        if absent:
            raise ValueError(
                f"{source} holds no records of training seed {', '.join(map(str, absent))} (its seeds: "
                f"{', '.join(map(str, held)) or 'none'}); select among those (FILE@SEED,SEED)"
            )
        kept = [r for r in self.records if r.train_seed in seeds]
        return Results(kept, methods=self.methods(), tasks=self.tasks())

    @classmethod
    def load(cls, path: str | Path) -> Results:
        """Read a results file. ``FILE@SEEDS`` (``runs.json@0``, ``runs.json@0,2``) reads only those training
        seeds' records (``split_seed_selection``)."""
        path, seeds = split_seed_selection(path)
        if not path.is_file():
            raise FileNotFoundError(f"no results file at {path}")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e}); is the file truncated?") from e
        results = cls.from_json(data, source=str(path))
        return results if seeds is None else results.of_seeds(seeds, source=str(path))

    @classmethod
    def load_all(cls, paths: Sequence[str | Path], tags: Mapping[str, str] | None = None) -> Results:
        """Several results files read as one: the parts of an experiment (``biroad bench NAME --methods ... |
        --compositions ... | --seeds ...`` writes each part's file), e.g. a composition's second training seed beside
        the whole's first. A record that two files both hold (the same method, composition, task, configuration
        and training seed) is taken once where both hold the same record (its episodes and provenance: a run that
        two parts share, such as the plain actor each ablation part reuses), and refused, naming both files, where
        they differ: one of them is the right one, not both.
        ``tags``: a file (as given in ``paths``) -> a tag that its methods' labels get, ``"3DFA"`` -> ``"3DFA
        [TAG]"``, so that two studies of the same methods (another training budget) sit side by side."""
        if not paths:
            raise ValueError("give at least one results file")
        same = lambda p: os.path.normpath(str(p))  # noqa: E731  ./a.json is a.json
        tags = {same(p): t for p, t in (tags or {}).items()}
        unknown = [p for p in tags if p not in map(same, paths)]
        if unknown:
            given = [str(p) for p in paths]
            raise ValueError(
                f"tags for {unknown}, which are not among the results files given ({given}): name each tagged file "
                "as one of them"
            )
        loaded = [(str(p), cls.load(p).tagged(tags[same(p)]) if same(p) in tags else cls.load(p)) for p in paths]
        if len(loaded) == 1:
            return loaded[0][1]
        methods = dict.fromkeys(m for _, r in loaded for m in r.methods())
        out = cls(methods=list(methods), tasks=list(dict.fromkeys(t for _, r in loaded for t in r.tasks())))
        source: dict[tuple[str, str, str, str, int], tuple[str, Record]] = {}
        for where, results in loaded:
            for rec in results.records:
                if rec.key in source:
                    if source[rec.key][1] == rec:
                        continue  # the same evaluation, in both files
                    m, c, t, r, s = rec.key
                    raise ValueError(
                        f"{source[rec.key][0]} and {where} both hold method={m!r}, composition={c!r}, task={t!r}, "
                        f"role_config={r!r}, train_seed={s}, with other episodes or provenance: give only one of "
                        "them for it"
                    )
                source[rec.key] = (where, rec)
                out._insert(rec, where=where)
        return out


def _average(items: Sequence[RoleMetrics]) -> RoleMetrics:
    """Mean over training seeds of rate-only metrics (no intervals)."""
    tasks = list(items[0].per_task)

    def mean_of(get: Any) -> float:
        return float(sum(get(m) for m in items) / len(items))

    per_task = {
        t: TaskMetrics(**{n: mean_of(lambda m, t=t, n=n: m.per_task[t].value(n)) for n in METRIC_NAMES}) for t in tasks
    }
    agg = {n: mean_of(lambda m, n=n: m.value(n)) for n in METRIC_NAMES}
    return RoleMetrics(**agg, per_task=per_task, n_seeds=len(items), confidence=items[0].confidence)
