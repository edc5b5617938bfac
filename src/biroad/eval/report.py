"""Render a results file in the paper's two table layouts and as a bar plot.

* **Summary** (the paper's main table): one row per method; for each training composition the
  configuration-level averages "Base / Rev.", then Mean, HM, Worst and Gap. With per-episode outcomes
  each number carries its 95% interval.
* **Per task** (the supplementary's table): one block per composition, one row per method, one
  "base / reversed" column per task and the configuration-level average.

Each renders as Markdown, LaTeX (booktabs) or TSV. Best and second-best entries are marked per column
(bold / underline in LaTeX, bold / italic in Markdown), as in the paper. ``plot_per_task`` draws base vs
reversed success per task and method (PNG). ``write_report`` writes all of them into one folder.

The results-file schema is documented in ``biroad.eval.results``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Literal

from biroad._io import atomic_write_text
from biroad.eval.metrics import HIGHER_IS_BETTER, METRIC_LABELS, Interval, RoleMetrics
from biroad.eval.results import Results, composition_label, task_label

__all__ = [
    "FORMATS",
    "Results",
    "per_task_table",
    "plot_per_task",
    "summary_table",
    "write_report",
]

Format = Literal["markdown", "latex", "tsv"]
FORMATS: tuple[str, ...] = ("markdown", "latex", "tsv")
_SUFFIX = {"markdown": "md", "latex": "tex", "tsv": "tsv"}
_SUMMARY_METRICS = ("mean", "hm", "worst", "gap")
_MISSING = {"markdown": "–", "latex": "--", "tsv": ""}


def _check_format(fmt: str) -> None:
    if fmt not in FORMATS:
        raise ValueError(f"unknown table format {fmt!r}; expected one of {', '.join(FORMATS)}")


_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
}


def _latex_escape(text: str) -> str:
    return "".join(_LATEX_SPECIAL.get(ch, ch) for ch in text)


def _ranks(values: dict[str, float], higher: bool) -> dict[str, int]:
    """1 for the best, 2 for the second best (ties share), 0 otherwise; needs >= 2 entries."""
    if len(values) < 2:
        return dict.fromkeys(values, 0)
    distinct = sorted(set(values.values()), reverse=higher)
    best = distinct[0]
    second = distinct[1] if len(distinct) > 1 and len(values) >= 3 else None
    return {k: 1 if v == best else 2 if v == second else 0 for k, v in values.items()}


def _mark(text: str, rank: int, fmt: str) -> str:
    if rank == 1:
        return {"markdown": f"**{text}**", "latex": rf"\textbf{{{text}}}", "tsv": text}[fmt]
    if rank == 2:
        return {"markdown": f"*{text}*", "latex": rf"\underline{{{text}}}", "tsv": text}[fmt]
    return text


def _with_ci(text: str, ci: Interval | None, fmt: str) -> str:
    if ci is None or fmt == "tsv":
        return text
    span = f"[{ci.low:.1f}, {ci.high:.1f}]"
    return f"{text} {span}" if fmt == "markdown" else rf"{text}{{\scriptsize\,{span}}}"


def _rate_text(v: float) -> str:
    """Per-task success rates: integers as the paper prints them, else one decimal."""
    return f"{v:.0f}" if abs(v - round(v)) < 1e-9 else f"{v:.1f}"


def _collect(
    results: Results, methods: Sequence[str] | None, compositions: Sequence[str] | None
) -> tuple[list[str], list[str], dict[tuple[str, str], RoleMetrics]]:
    methods = list(methods) if methods is not None else results.methods()
    comps = list(compositions) if compositions is not None else results.compositions()
    if not methods or not comps:
        raise ValueError("the results hold no records to render")
    metrics = {(m, c): results.metrics(m, c) for m in methods for c in comps if results.has(m, c)}
    return methods, comps, metrics


def _task_sets_note(metrics: dict[tuple[str, str], RoleMetrics]) -> str | None:
    sets = {frozenset(m.per_task) for m in metrics.values()}
    if len(sets) > 1:
        return "note: rows average over different task sets, so they are not directly comparable"
    return None


# --------------------------------------------------------------------------------------------------
# Summary table


def summary_table(
    results: Results,
    *,
    fmt: Format = "markdown",
    methods: Sequence[str] | None = None,
    compositions: Sequence[str] | None = None,
    show_ci: bool = True,
    highlight: bool = True,
) -> str:
    """The paper's main-table layout (Config.-level Avg., Mean, HM, Worst, Gap per composition)."""
    _check_format(fmt)
    methods, comps, metrics = _collect(results, methods, compositions)
    ranks: dict[tuple[str, str], dict[str, int]] = {}
    for c in comps:
        for name in ("base", "rev", *_SUMMARY_METRICS):
            vals = {m: metrics[(m, c)].value(name) for m in methods if (m, c) in metrics}
            ranks[(c, name)] = _ranks(vals, HIGHER_IS_BETTER[name]) if highlight else {}

    def cell(m: str, c: str, name: str) -> str:
        rm = metrics[(m, c)]
        text = _mark(f"{rm.value(name):.2f}", ranks[(c, name)].get(m, 0), fmt)
        return _with_ci(text, rm.ci.get(name) if show_ci else None, fmt)

    rows: list[list[str]] = []
    for m in methods:
        row = [_latex_escape(m) if fmt == "latex" else m]
        for c in comps:
            if (m, c) not in metrics:
                row += [_MISSING[fmt]] * (2 if fmt == "tsv" else 1) + [_MISSING[fmt]] * 4
                if fmt == "tsv" and show_ci:
                    row += [""] * 12
                continue
            if fmt == "tsv":
                rm = metrics[(m, c)]
                names = ("base", "rev", *_SUMMARY_METRICS)
                row += [f"{rm.value(n):.4f}" for n in names]
                if show_ci:
                    for n in names:
                        ci = rm.ci.get(n)
                        row += [f"{ci.low:.4f}", f"{ci.high:.4f}"] if ci else ["", ""]
                continue
            sep = " / " if fmt == "markdown" else r"\,/\,"
            row.append(cell(m, c, "base") + sep + cell(m, c, "rev"))
            row += [cell(m, c, n) for n in _SUMMARY_METRICS]
        rows.append(row)

    note = _task_sets_note(metrics)
    if fmt == "tsv":
        names = ("base", "rev", *_SUMMARY_METRICS)
        header = ["method"]
        for c in comps:
            header += [f"{c}/{n}" for n in names]
            if show_ci:
                header += [f"{c}/{n}_{end}" for n in names for end in ("lo", "hi")]
        return "\n".join("\t".join(r) for r in [header, *rows]) + "\n"
    arrows = {n: "↑" if HIGHER_IS_BETTER[n] else "↓" for n in _SUMMARY_METRICS}
    if fmt == "markdown":
        header = ["Method"]
        for c in comps:
            lab = composition_label(c)
            header += [f"{lab} Base / Rev. ↑"] + [f"{lab} {METRIC_LABELS[n]} {arrows[n]}" for n in _SUMMARY_METRICS]
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        if show_ci and any(rm.ci for rm in metrics.values()):
            lines.append("")
            lines.append("Brackets: 95% bootstrap intervals over evaluation episodes and training seeds.")
        if note:
            lines += ["", note]
        return "\n".join(lines) + "\n"
    # LaTeX (booktabs)
    tex_arrow = {n: r"$\uparrow$" if HIGHER_IS_BETTER[n] else r"$\downarrow$" for n in _SUMMARY_METRICS}
    spec = "@{}l " + " | ".join("ccccc" for _ in comps) + "@{}"
    top = [""] + [rf"\multicolumn{{5}}{{c}}{{{_latex_escape(composition_label(c))}}}" for c in comps]
    rules = " ".join(rf"\cmidrule(lr){{{2 + 5 * i}-{6 + 5 * i}}}" for i in range(len(comps)))
    sub = ["Method"]
    for _ in comps:
        sub += [r"Config.-level Avg. $\uparrow$"] + [f"{METRIC_LABELS[n]} {tex_arrow[n]}" for n in _SUMMARY_METRICS]
    lines = [
        rf"\begin{{tabular}}{{{spec}}}",
        r"\toprule",
        " & ".join(top) + r" \\",
        rules,
        " & ".join(sub) + r" \\",
        r"\midrule",
        *[" & ".join(r) + r" \\" for r in rows],
        r"\bottomrule",
        r"\end{tabular}",
    ]
    if note:
        lines.append(f"% {note}")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------------
# Per-task table


def per_task_table(
    results: Results,
    *,
    fmt: Format = "markdown",
    methods: Sequence[str] | None = None,
    compositions: Sequence[str] | None = None,
    highlight: bool = True,
) -> str:
    """The supplementary's per-task layout: "base / reversed" per task, one block per composition."""
    _check_format(fmt)
    methods, comps, metrics = _collect(results, methods, compositions)
    tasks = results.tasks()
    blocks: list[tuple[str, list[list[str]]]] = []
    for c in comps:
        present = [m for m in methods if (m, c) in metrics]
        ranks: dict[tuple[str, str], dict[str, int]] = {}
        for t in [*tasks, None]:
            for side in ("base", "rev"):
                vals = {
                    m: (metrics[(m, c)] if t is None else metrics[(m, c)].per_task[t]).value(side)
                    for m in present
                    if t is None or t in metrics[(m, c)].per_task
                }
                ranks[(t or "", side)] = _ranks(vals, True) if highlight else {}
        rows = []
        for m in present:
            rm = metrics[(m, c)]
            row = [_latex_escape(m) if fmt == "latex" else m]
            for t in [*tasks, None]:
                if t is not None and t not in rm.per_task:
                    row += [_MISSING[fmt]] * (2 if fmt == "tsv" else 1)
                    continue
                src = rm if t is None else rm.per_task[t]
                b, r = src.base, src.rev
                if fmt == "tsv":
                    row += [f"{b:.4f}", f"{r:.4f}"]
                    continue
                text = (lambda v: f"{v:.2f}") if t is None else _rate_text
                sep = " / " if fmt == "markdown" else r"\,/\,"
                row.append(
                    _mark(text(b), ranks[(t or "", "base")].get(m, 0), fmt)
                    + sep
                    + _mark(text(r), ranks[(t or "", "rev")].get(m, 0), fmt)
                )
            rows.append(row)
        blocks.append((c, rows))

    if fmt == "tsv":
        header = ["method", "composition"]
        header += [f"{t}/{s}" for t in [*tasks, "avg"] for s in ("base", "rev")]
        lines = ["\t".join(header)]
        lines += ["\t".join([r[0], c, *r[1:]]) for c, rows in blocks for r in rows]
        return "\n".join(lines) + "\n"
    if fmt == "markdown":
        header = ["Method", *[task_label(t) for t in tasks], "Config. Avg."]
        out = []
        for c, rows in blocks:
            out.append(f"**{composition_label(c)}** — success rate (%, base / reversed)")
            out.append("")
            out.append("| " + " | ".join(header) + " |")
            out.append("|" + "---|" * len(header))
            out += ["| " + " | ".join(r) + " |" for r in rows]
            out.append("")
        return "\n".join(out)
    ncol = len(tasks) + 2
    lines = [rf"\begin{{tabular}}{{@{{}}l{'c' * (ncol - 1)}@{{}}}}", r"\toprule"]
    header = ["Method", *[_latex_escape(task_label(t)) for t in tasks], "Config. Avg."]
    for i, (c, rows) in enumerate(blocks):
        if i:
            lines.append(r"\midrule")
        lines.append(
            rf"\multicolumn{{{ncol}}}{{c}}{{\textbf{{{_latex_escape(composition_label(c))}}} "
            r"(success rate, \%, base / reversed)} \\"
        )
        lines.append(r"\midrule")
        lines.append(" & ".join(header) + r" \\")
        lines.append(r"\midrule")
        lines += [" & ".join(r) + r" \\" for r in rows]
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------------
# Plot


def plot_per_task(
    results: Results,
    path: str | Path,
    *,
    methods: Sequence[str] | None = None,
    compositions: Sequence[str] | None = None,
) -> Path:
    """Bar plot (PNG) of base vs reversed success per task and method, one panel per composition.

    Solid bars are the base-role configuration, hatched bars the role-reversed one; error bars are
    Wilson intervals when per-episode outcomes are known.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    methods, comps, metrics = _collect(results, methods, compositions)
    tasks = results.tasks()
    labels = [task_label(t) for t in tasks] + ["Avg."]
    fig, axes = plt.subplots(
        len(comps),
        1,
        figsize=(max(6.0, 1.3 * len(labels) * max(1, len(methods)) / 2 + 2), 3.2 * len(comps)),
        squeeze=False,
    )
    colours = plt.get_cmap("tab10")
    width = 0.8 / (2 * max(1, len(methods)))
    for ax, c in zip(axes[:, 0], comps, strict=True):
        for j, m in enumerate(methods):
            if (m, c) not in metrics:
                continue
            rm = metrics[(m, c)]
            for k, side in enumerate(("base", "rev")):
                xs, ys, err_lo, err_hi = [], [], [], []
                for i, t in enumerate([*tasks, None]):
                    src = rm if t is None else rm.per_task.get(t)
                    if src is None:
                        continue
                    v = src.value(side)
                    ci = src.ci.get(side) if src.ci else None
                    xs.append(i - 0.4 + width * (2 * j + k + 0.5))
                    ys.append(v)
                    err_lo.append(v - ci.low if ci else 0.0)
                    err_hi.append(ci.high - v if ci else 0.0)
                ax.bar(
                    xs,
                    ys,
                    width,
                    color=colours(j % 10),
                    alpha=1.0 if k == 0 else 0.55,
                    hatch=None if k == 0 else "//",
                    edgecolor="black",
                    linewidth=0.4,
                    yerr=[err_lo, err_hi] if any(err_lo) or any(err_hi) else None,
                    error_kw={"elinewidth": 0.6, "capsize": 1.5},
                    label=f"{m} ({'base' if k == 0 else 'reversed'})",
                )
        ax.set_xticks(range(len(labels)), labels, rotation=30, ha="right", fontsize=8)
        ax.set_ylim(0, 105)
        ax.set_ylabel("success (%)")
        ax.set_title(f"Training composition {composition_label(c)}", fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=2, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)
    return path


# --------------------------------------------------------------------------------------------------


def write_report(
    results: Results,
    out_dir: str | Path,
    *,
    show_ci: bool = True,
    formats: Sequence[str] = FORMATS,
    plot: bool = True,
) -> list[Path]:
    """Write ``summary.{md,tex,tsv}``, ``per_task.{md,tex,tsv}`` and ``per_task.png`` into ``out_dir``.

    These are derived files: rendering again replaces them (the results file itself is never touched).
    """
    out_dir = Path(out_dir)
    written = []
    for fmt in formats:
        _check_format(fmt)
        ext = _SUFFIX[fmt]
        written.append(atomic_write_text(out_dir / f"summary.{ext}", summary_table(results, fmt=fmt, show_ci=show_ci)))
        written.append(atomic_write_text(out_dir / f"per_task.{ext}", per_task_table(results, fmt=fmt)))
    if plot:
        written.append(plot_per_task(results, out_dir / "per_task.png"))
    return written
