"""The paper's six claims, each given a verdict from this project's results files (``biroad claims``).

Every claim is decided by *findings*: a paired contrast of methods evaluated on the same held-out episodes
(``biroad.eval.paired.contrast``: B − A, or a difference of differences), or, for the branch analysis, a probe
accuracy against chance. A finding **supports** the claim when its 95% interval lies above 0, **contradicts** it
when the interval lies below 0, and is **unresolved** when the interval holds 0. A claim is

* **confirmed** when every one of its findings is measured and supports it,
* **not confirmed** when at least one finding contradicts it (whatever is not measured yet),
* **inconclusive** otherwise: some finding's interval holds 0, or part of the claim is not measured yet (a
  method missing from the files given) and none measured contradicts it,
* **not measured** when none of the results files it needs was given.

The sign rule is deliberately plain: it says which direction the evaluation resolves, and each finding's interval
is printed beside its verdict, so "inconclusive" with a narrow interval (no effect larger than a few points) reads
differently from one with a wide interval (too few seeds or episodes). The claims follow the paper's text:

1. BiRoAD raises Mean, HM and Worst at 50:50 and at 95:5 (each backbone: B − A).
2. The gains are larger at 95:5 ((B − A) at 95:5 − (B − A) at 50:50, for Mean, HM and Worst).
3. Late beats early and middle on the minority configuration (Rev. at 95:5), and full is best (Mean at 95:5
   against every other placement, direct and the param-matched MLP).
4. The param-matched MLP gains less on the minority configuration (Rev. at 95:5: full − MLP, which is full's
   gain over the plain actor minus the MLP's).
5. Arm-swap augmentation and minority oversampling gain less than BiRoAD (Mean at 95:5: BiRoAD − each).
6. The antisymmetric features carry the role and the symmetric ones do not (linear-probe accuracy, averaged over
   the families, against 50%; the interval resamples the families). The symmetric update is the same for both arms
   while their roles differ, so its probe is at chance by construction (``biroad.eval.branches``): that half of the
   claim holds for any model and is reported, not tested.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from biroad.eval.metrics import METRIC_LABELS, Interval
from biroad.eval.paired import Term, contrast
from biroad.eval.results import (
    Results,
    composition_label,
    parse_seed_selection,
    pool_simd,
    split_seed_selection,
)

__all__ = [
    "CLAIMS",
    "SOURCES",
    "ClaimLabels",
    "ClaimVerdict",
    "Finding",
    "claims_page",
    "evaluate_claims",
    "provenance",
    "relative_link",
]

# The results files the claims read, by the ``biroad bench`` experiment that writes them.
SOURCES: dict[str, str] = {
    "main-flow": "the 3DFA-style flow actor ± BiRoAD at 50:50 and 95:5 (`biroad bench main-flow`)",
    "main-pi0": "the π0-style policy ± BiRoAD at 50:50 and 95:5 (`biroad bench main-pi0`)",
    "ablations": "the ablation table at 95:5 (`biroad bench ablations`)",
    "data-baselines": "the data-level baselines at 95:5 (`biroad bench data-baselines`)",
    "branches": "branch analyses of BiRoAD models (`biroad analyze branches RUN --data STORE --out F`)",
}

CLAIMS: dict[int, str] = {
    1: "BiRoAD raises Mean, HM and Worst at 50:50 and 95:5",
    2: "The gains are larger at 95:5",
    3: "Late beats early and middle on the minority configuration, and full is best",
    4: "The param-matched MLP gains less on the minority configuration",
    5: "Arm-swap augmentation and minority oversampling gain less than BiRoAD",
    6: "Antisymmetric features carry the role and symmetric ones do not",
}

BALANCED, IMBALANCED = "50_50", "95_5"


@dataclass(frozen=True)
class ClaimLabels:
    """The method labels the bench's experiments write (``biroad bench``'s ``method_label``; a test keeps these in
    step with the bench)."""

    flow: str = "3DFA"
    flow_biroad: str = "3DFA + BiRoAD"
    pi0: str = "π0-arch. (from scratch)"
    pi0_biroad: str = "π0-arch. (from scratch) + BiRoAD"
    placements: Mapping[str, str] = field(
        default_factory=lambda: {
            "direct": "3DFA + BiRoAD (direct)",
            "early": "3DFA + BiRoAD (early)",
            "middle": "3DFA + BiRoAD (middle)",
            "late": "3DFA + BiRoAD (late)",
            "middle+late": "3DFA + BiRoAD (middle_late)",
        }
    )
    param_matched_mlp: str = "3DFA + Param.-matched MLP (full)"
    arm_swap: str = "3DFA + arm-swap augmentation"
    oversampling: str = "3DFA + minority oversampling"


@dataclass(frozen=True)
class Finding:
    """One measured contrast or probe, in percentage points, with its interval and what it says of the claim."""

    label: str
    value: float
    ci: Interval
    source: str  # a key of SOURCES
    n_seeds: int | None = None
    n_episodes: int | None = None  # paired episodes per term and seed (None: a probe)
    item: int | None = None  # which of the source's files it comes from (the branch analyses), None: its one file

    @property
    def reads(self) -> str:
        if self.ci.low > 0:
            return "supports"
        if self.ci.high < 0:
            return "contradicts"
        return "unresolved"


@dataclass(frozen=True)
class ClaimVerdict:
    number: int
    claim: str
    findings: list[Finding]
    missing: list[str]  # the parts not measured, each saying which results file would measure it
    note: str = ""

    @property
    def verdict(self) -> str:
        reads = [f.reads for f in self.findings]
        if not reads:
            return "not measured"
        if "contradicts" in reads:
            return "not confirmed"
        if all(r == "supports" for r in reads) and not self.missing:
            return "confirmed"
        return "inconclusive"

    @property
    def deciding(self) -> Finding | None:
        """The finding that decides the verdict: the most contradicting one (lowest upper bound) for "not
        confirmed", the weakest supporting one (lowest lower bound) for "confirmed", and for "inconclusive" the
        unresolved one with the lowest estimate (or, with every finding supporting and part of the claim not
        measured, the weakest supporting one)."""
        if not self.findings:
            return None
        verdict = self.verdict
        if verdict == "not confirmed":
            return min((f for f in self.findings if f.reads == "contradicts"), key=lambda f: f.ci.high)
        unresolved = [f for f in self.findings if f.reads == "unresolved"]
        if verdict == "confirmed" or not unresolved:  # or inconclusive for what is not measured yet
            return min(self.findings, key=lambda f: f.ci.low)
        return min(unresolved, key=lambda f: f.value)


def _load_results(path: str | Path | Results | None) -> Results | None:
    if path is None or isinstance(path, Results):
        return path
    return Results.load(path)


def _has(results: Results, *methods_at: tuple[str, str]) -> list[str]:
    """The ``method at composition`` pairs of ``methods_at`` that ``results`` lacks."""
    return [f"{m} at {composition_label(c)}" for m, c in methods_at if not results.has(m, c)]


def _term(method: str) -> str:
    """A method label as a term of a difference: in parentheses where it has parts (``(3DFA + BiRoAD)``)."""
    return f"({method})" if " + " in method else method


def _diff(b: str, a: str) -> str:
    return f"{_term(b)} − {_term(a)}"


def _contrast_finding(results: Results, source: str, label: str, terms: Sequence[Term], metric: str) -> Finding:
    c = contrast(results, terms)
    return Finding(
        f"{label}, {METRIC_LABELS[metric]}",
        c.value[metric],
        c.ci[metric],
        source,
        n_seeds=c.n_seeds,
        n_episodes=c.n_episodes,
    )


def _claim_gains(sources: Mapping[str, Results | None], labels: ClaimLabels, larger_at_95_5: bool) -> ClaimVerdict:
    number = 2 if larger_at_95_5 else 1
    findings: list[Finding] = []
    missing: list[str] = []
    for key, a, b in (("main-flow", labels.flow, labels.flow_biroad), ("main-pi0", labels.pi0, labels.pi0_biroad)):
        res = sources.get(key)
        if res is None:
            missing.append(f"{_diff(b, a)}: give the `{key}` results file")
            continue
        lacks = _has(res, *((m, c) for m in (a, b) for c in (BALANCED, IMBALANCED)))
        if lacks:
            missing.append(f"{_diff(b, a)}: the `{key}` file lacks {', '.join(lacks)}")
            if larger_at_95_5:
                continue
        for metric in ("mean", "hm", "worst"):
            if larger_at_95_5:
                terms = ((1, b, IMBALANCED), (-1, a, IMBALANCED), (-1, b, BALANCED), (1, a, BALANCED))
                label = f"[{_diff(b, a)}] at 95:5 − at 50:50"
                findings.append(_contrast_finding(res, key, label, terms, metric))
                continue
            for comp in (BALANCED, IMBALANCED):
                if res.has(a, comp) and res.has(b, comp):
                    terms = ((1, b, comp), (-1, a, comp))
                    findings.append(
                        _contrast_finding(res, key, f"{_diff(b, a)} at {composition_label(comp)}", terms, metric)
                    )
    return ClaimVerdict(number, CLAIMS[number], findings, missing)


def _claim_pairs(
    number: int, res: Results | None, key: str, pairs: Sequence[tuple[str, str, str]], note: str = ""
) -> ClaimVerdict:
    """A claim made of ``b`` − ``a`` contrasts at 95:5, one metric each: ``pairs`` of (b, a, metric)."""
    if res is None:
        return ClaimVerdict(number, CLAIMS[number], [], [f"give the `{key}` results file"], note)
    findings, missing = [], []
    for b, a, metric in pairs:
        lacks = _has(res, (a, IMBALANCED), (b, IMBALANCED))
        if lacks:
            missing.append(f"{_diff(b, a)}: the `{key}` file lacks {', '.join(lacks)}")
            continue
        terms = ((1, b, IMBALANCED), (-1, a, IMBALANCED))
        findings.append(_contrast_finding(res, key, f"{_diff(b, a)} at 95:5", terms, metric))
    return ClaimVerdict(number, CLAIMS[number], findings, missing, note)


def _load_branches(paths: Sequence[str | Path | Mapping[str, Any]] | None) -> list[dict[str, Any]]:
    """Every analysis of the given files (or analyses), each with ``_item``: the index of the file it came from."""
    out: list[dict[str, Any]] = []
    for n, p in enumerate(paths or ()):
        if isinstance(p, Mapping):
            out.append({**p, "_item": n})
            continue
        path = Path(p)
        if not path.is_file():
            raise FileNotFoundError(f"no branch-analysis file at {path} (write one with `biroad analyze branches`)")
        data = json.loads(path.read_text(encoding="utf-8"))
        items = data if isinstance(data, list) else [data]
        for i, item in enumerate(items):
            if not isinstance(item, Mapping) or not isinstance(item.get("probes"), Mapping):
                raise ValueError(
                    f"{path}, item {i}: not a branch analysis (expected the JSON `biroad analyze branches --out` "
                    "writes: objects with 'method', 'composition' and 'probes')"
                )
            out.append({**item, "_item": n})
    return out


def _analysed(analysis: Mapping[str, Any]) -> str:
    """Which model an analysis is of: its method and composition, and its training seed where not 0."""
    seed = int(analysis.get("train_seed", 0))
    where = f"{analysis.get('method', '?')} at {composition_label(str(analysis.get('composition', '?')))}"
    return where + (f", training seed {seed}" if seed else "")


def _probe_finding(analysis: Mapping[str, Any], *, n_bootstrap: int = 2000, seed: int = 0) -> Finding:
    acc = np.array([100.0 * float(v["antisymmetric"]) for v in analysis["probes"].values()])
    rng = np.random.default_rng(seed)
    boot = acc[rng.integers(0, len(acc), size=(n_bootstrap, len(acc)))].mean(axis=1) - 50.0
    lo, hi = np.percentile(boot, [2.5, 97.5])
    label = f"{_analysed(analysis)}: antisymmetric probe accuracy − 50% ({len(acc)} families)"
    interval = Interval(float(lo), float(hi))
    return Finding(label, float(acc.mean() - 50.0), interval, "branches", item=analysis.get("_item"))


def _claim_branches(analyses: list[dict[str, Any]]) -> ClaimVerdict:
    if not analyses:
        return ClaimVerdict(6, CLAIMS[6], [], ["give branch-analysis files (`--branches`)"])
    sym = [100.0 * float(v["symmetric"]) for a in analyses for v in a["probes"].values()]
    note = (
        f"Symmetric probes: {min(sym):.1f}–{max(sym):.1f}% over every family and model, chance by construction "
        "(the symmetric update is the same for both arms while their roles differ), so that half of the claim "
        "is structural, not a finding. An antisymmetric probe above chance shows the role is linearly readable "
        "from that update; on its own it does not show the branch learned it (the left − right difference of an "
        "untrained model's features may carry it too)."
    )
    control = [
        f"{_analysed(a)} {100 * float(np.mean([v['difference'] for v in a['probes'].values()])):.1f}%"
        for a in analyses
        if all("difference" in v for v in a["probes"].values())
    ]
    if control:
        note += (
            " The control probe on each module's input difference (f_L − f_R)/2, the feature the antisymmetric "
            f"branch is computed from, task-averaged: {'; '.join(control)}."
        )
    return ClaimVerdict(6, CLAIMS[6], [_probe_finding(a) for a in analyses], [], note)


def evaluate_claims(
    *,
    main_flow: str | Path | Results | None = None,
    main_pi0: str | Path | Results | None = None,
    ablations: str | Path | Results | None = None,
    data_baselines: str | Path | Results | None = None,
    branches: Sequence[str | Path | Mapping[str, Any]] | None = None,
    labels: ClaimLabels | None = None,
) -> list[ClaimVerdict]:
    """Each of the six claims (module docstring) decided from the results files given; the others "not measured"."""
    labels = labels or ClaimLabels()
    sources = {
        "main-flow": _load_results(main_flow),
        "main-pi0": _load_results(main_pi0),
        "ablations": _load_results(ablations),
        "data-baselines": _load_results(data_baselines),
    }
    p = labels.placements
    full, mlp = labels.flow_biroad, labels.param_matched_mlp
    others = [p[k] for k in ("direct", "early", "middle", "late", "middle+late")] + [mlp]
    return [
        _claim_gains(sources, labels, larger_at_95_5=False),
        _claim_gains(sources, labels, larger_at_95_5=True),
        _claim_pairs(
            3,
            sources["ablations"],
            "ablations",
            [(p["late"], p["early"], "rev"), (p["late"], p["middle"], "rev")] + [(full, o, "mean") for o in others],
        ),
        _claim_pairs(
            4,
            sources["ablations"],
            "ablations",
            [(full, mlp, "rev")],
            note="Full − MLP on Rev. is full's gain over the plain actor minus the MLP's (the plain terms cancel).",
        ),
        _claim_pairs(
            5,
            sources["data-baselines"],
            "data-baselines",
            [(full, labels.arm_swap, "mean"), (full, labels.oversampling, "mean")],
        ),
        _claim_branches(_load_branches(branches)),
    ]


def _short_commits(text: str) -> str:
    """Every full commit hash in ``text`` cut to its first 12 digits (``A, resumed at step N on B`` stays whole)."""
    return re.sub(r"\b([0-9a-f]{12})[0-9a-f]{28}\b", r"\1", text)


def _pool_label(bench: Mapping[str, Any]) -> str:
    """A record's training pool: its digest's first 12 digits, with numpy's SIMD level of the machine that collected
    it where the record says (``meta.bench.platform``: a pool collected again elsewhere has another digest)."""
    digest = str((bench.get("pool") or {}).get("train", "?"))[:12]
    made_on = pool_simd(bench)
    return f"{digest} ({made_on})" if made_on else digest


def provenance(results: Results) -> str:
    """One line on where a results file's numbers come from: its methods, training seeds, and the pool digests (with
    where they were collected) and commits its records carry (``meta.bench``, written by ``biroad bench``), or that
    it carries none."""
    seeds = sorted({r.train_seed for r in results.records})
    benches = [r.meta.get("bench") for r in results.records if isinstance(r.meta.get("bench"), Mapping)]
    text = (
        f"{len(results.methods())} methods, training seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}"
    )
    if not benches:
        return text + "; pool and commit not recorded (written before `biroad bench` recorded them)"
    pools = sorted({_pool_label(b) for b in benches})
    trained = sorted({_short_commits(str(b.get("trained_commit") or "?")) for b in benches})
    unrecorded = len(results.records) - len(benches)
    return f"{text}; training pool {', '.join(pools)}; trained at {', '.join(trained)}" + (
        f"; {unrecorded} records without provenance" if unrecorded else ""
    )


def _fmt(f: Finding) -> str:
    return f"{f.value:+.2f} [{f.ci.low:+.1f}, {f.ci.high:+.1f}]"


def claims_page(
    verdicts: Sequence[ClaimVerdict],
    *,
    links: Mapping[str, Sequence[str]] | None = None,
    command: str | None = None,
    sources: Mapping[str, str] | None = None,
) -> str:
    """Markdown: a summary table (claim, verdict, the deciding interval) and one section per claim with every
    finding. ``links``: per source key, the results files (paths relative to the page) to link; ``sources``: per
    source key, a line on its provenance (``provenance``)."""
    links = links or {}

    def source_text(key: str, item: int | None = None) -> str:
        files = list(links.get(key) or ())
        if item is not None and item < len(files):
            files = [files[item]]
        return ", ".join(_file_link(f) for f in files) or f"`{key}`"

    lines = ["# The paper's claims, measured here", ""]
    if command:
        lines += [f"Written by `{command}`.", ""]
    lines += [
        "A finding is a paired contrast on the same held-out episodes (or a probe accuracy against chance), in "
        "percentage points with its 95% interval: it **supports** a claim when the interval lies above 0, "
        "**contradicts** it when it lies below 0, and is **unresolved** when it holds 0. A claim is **confirmed** "
        "when every finding supports it and none is missing, **not confirmed** when one contradicts it, "
        "**inconclusive** otherwise (a finding unresolved, or a part not measured yet).",
        "",
        "| # | Claim | Verdict | Deciding finding | Estimate [95% CI] | Results |",
        "|---|---|---|---|---|---|",
    ]
    for v in verdicts:
        d = v.deciding
        keys = list(dict.fromkeys(f.source for f in v.findings))
        lines.append(
            f"| {v.number} | {v.claim} | **{v.verdict}**{' (part not measured)' if v.missing and v.findings else ''} | "
            f"{d.label if d else '—'} | {_fmt(d) if d else '—'} | "
            f"{', '.join(source_text(k) for k in keys) or '—'} |"
        )
    for v in verdicts:
        lines += ["", f"## {v.number}. {v.claim}: {v.verdict}", ""]
        if v.findings:
            lines += [
                "| Finding | Estimate [95% CI] | Seeds | Episodes | Reads | Results |",
                "|---|---|---|---|---|---|",
            ]
            for f in v.findings:
                seeds = "—" if f.n_seeds is None else str(f.n_seeds)
                episodes = "—" if f.n_episodes is None else str(f.n_episodes)
                where = source_text(f.source, f.item)
                lines.append(f"| {f.label} | {_fmt(f)} | {seeds} | {episodes} | {f.reads} | {where} |")
        for m in v.missing:
            lines.append(f"- Not measured: {m}.")
        if v.note:
            lines += ["", v.note]
    one_seed = sorted({f.source for v in verdicts for f in v.findings if f.n_seeds == 1})
    if one_seed:
        lines += [
            "",
            f"The findings with 1 under Seeds (from {', '.join(f'`{k}`' for k in one_seed)}) stand on one training "
            "seed: their intervals resample episodes only, so a seed's own variation is not in them.",
        ]
    if sources:
        lines += ["", "## Sources", ""]
        lines += [f"- {source_text(k)} ({SOURCES.get(k, k)}): {text}." for k, text in sources.items()]
    return "\n".join(lines) + "\n"


def _file_link(link: str) -> str:
    """A results file's Markdown link: ``[runs.json](runs.json)``; one given with a seed selection (``runs.json@0``)
    links the file and says which seeds were read, ``[runs.json, seed 0](runs.json)``."""
    file, seeds = parse_seed_selection(link)  # a link relative to the page: read by its form, not looked up
    if seeds is None:
        return f"[{Path(link).name}]({link})"
    return f"[{Path(file).name}, seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}]({file})"


def relative_link(target: str | Path, page: str | Path | None) -> str:
    """``target`` as a link from the page at ``page`` (its folder), or as given without a page; a seed selection
    (``runs.json@0``) stays on it."""
    if page is None:
        return str(target)
    file, seeds = split_seed_selection(target)
    rel = os.path.relpath(file.resolve(), Path(page).resolve().parent)
    return rel if seeds is None else f"{rel}@{','.join(map(str, seeds))}"
