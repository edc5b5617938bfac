"""Tests of the results file and the rendered reports."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest

from biroad.eval.report import per_task_table, plot_per_task, summary_table, write_report
from biroad.eval.results import RESULTS_SCHEMA_VERSION, Results, composition_label, task_label
from tests.helpers import PAPER_ROWS, PAPER_TASKS, paper_results


def test_names():
    assert composition_label("95_5") == "95:5" and composition_label("custom") == "custom"
    assert task_label("put_item_in_drawer") == "Put item in drawer"


@pytest.mark.parametrize("outcomes", [False, True])
def test_round_trip(tmp_path, outcomes):
    res = paper_results(outcomes=outcomes)
    path = res.save(tmp_path / "results.json")
    data = json.loads(path.read_text())
    assert data["schema_version"] == RESULTS_SCHEMA_VERSION and data["format"] == "biroad-results"
    back = Results.load(path)
    assert [r.to_json() for r in back.records] == [r.to_json() for r in res.records]
    assert back.methods() == ["3DFA", "3DFA + BiRoAD"]
    assert back.compositions() == ["95_5", "50_50"]
    assert back.tasks() == list(PAPER_TASKS)
    m = back.metrics("3DFA", "95_5")
    assert [round(m.value(n), 2) for n in ("base", "rev", "mean", "hm", "worst", "gap")] == pytest.approx(
        PAPER_ROWS[("3DFA", "95_5")], abs=0.006
    )
    assert bool(m.ci) == outcomes


def test_save_never_overwrites_silently(tmp_path):
    res = paper_results()
    path = res.save(tmp_path / "r.json")
    before = path.read_text()
    with pytest.raises(FileExistsError, match="overwrite"):
        Results().save(path)
    assert path.read_text() == before
    res.save(path, overwrite=True)


def test_duplicate_and_inconsistent_records_are_refused():
    res = Results()
    res.add("m", "50_50", "handover", "base", success_rate=50)
    with pytest.raises(ValueError, match="duplicate"):
        res.add("m", "50_50", "handover", "base", success_rate=60)
    res.add("m", "50_50", "handover", "base", success_rate=60, train_seed=1)  # another seed is fine
    with pytest.raises(ValueError, match="disagrees"):
        res.add("m", "50_50", "drawer", "base", success_rate=60, outcomes=[True, False])
    with pytest.raises(ValueError, match="role_config"):
        res.add("m", "50_50", "drawer", "mirrored", success_rate=60)
    with pytest.raises(ValueError, match="give success_rate"):
        res.add("m", "50_50", "drawer", "base")
    with pytest.raises(ValueError, match="percentage"):
        res.add("m", "50_50", "drawer", "base", success_rate=0.5e3)


def test_incomplete_groups_are_explained():
    res = Results()
    res.add("m", "95_5", "handover", "base", success_rate=50)
    with pytest.raises(ValueError, match="handover/reversed"):
        res.metrics("m", "95_5")
    with pytest.raises(KeyError, match="no records"):
        res.metrics("other", "95_5")


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ('{"format": "biroad-results", "schema_version": 1, "records": [', "truncated"),
        ('{"format": "something-else", "schema_version": 1, "records": []}', "not a biroad results"),
        ('{"format": "biroad-results", "schema_version": 99, "records": []}', "schema version 99"),
        ('{"format": "biroad-results", "schema_version": 1, "records": [{"method": "m"}]}', "record 0"),
    ],
)
def test_bad_files_are_reported(tmp_path, content, match):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(ValueError, match=match):
        Results.load(path)
    with pytest.raises(FileNotFoundError):
        Results.load(tmp_path / "missing.json")


def test_several_training_seeds_with_rates_average_the_metrics():
    res = Results()
    for seed, (b, r) in enumerate([(100, 0), (0, 100)]):
        res.add("m", "95_5", "t", "base", success_rate=b, train_seed=seed)
        res.add("m", "95_5", "t", "reversed", success_rate=r, train_seed=seed)
    m = res.metrics("m", "95_5")
    assert m.n_seeds == 2
    assert m.base == 50 and m.gap == 100 and m.hm == 0  # per-seed metrics averaged


def test_summary_markdown_layout():
    text = summary_table(paper_results(), show_ci=False)
    lines = text.strip().splitlines()
    assert lines[0].startswith("| Method | 95:5 Base / Rev. ↑ | 95:5 Mean ↑")
    assert "50:50 Gap ↓" in lines[0]
    row = next(line for line in lines if line.startswith("| 3DFA |"))
    assert "81.25 / 50.00" in row and "65.62" in row and "56.56" in row and "37.75" in row
    best = next(line for line in lines if line.startswith("| 3DFA + BiRoAD |"))
    assert "**90.50** / **63.25**" in best and "**27.25**" in best  # lower gap is better


def test_summary_with_intervals():
    text = summary_table(paper_results(outcomes=True))
    row = next(line for line in text.splitlines() if line.startswith("| 3DFA |"))
    assert "81.25 [" in row and "bootstrap" in text


def test_summary_latex_is_booktabs():
    tex = summary_table(paper_results(), fmt="latex", show_ci=False)
    for piece in (
        r"\toprule",
        r"\midrule",
        r"\bottomrule",
        r"\cmidrule(lr){2-6}",
        r"\multicolumn{5}{c}{95:5}",
        r"81.25\,/\,50.00",
        r"\textbf{76.88}",
        r"Gap $\downarrow$",
    ):
        assert piece in tex, piece
    assert tex.count(r"\\") == 4  # two header rows and one row per method
    tex_ci = summary_table(paper_results(outcomes=True), fmt="latex")
    assert r"{\scriptsize\," in tex_ci


def test_summary_tsv_parses_back_to_the_metrics():
    res = paper_results(outcomes=True)
    rows = list(csv.DictReader(io.StringIO(summary_table(res, fmt="tsv")), delimiter="\t"))
    assert [r["method"] for r in rows] == res.methods()
    for r in rows:
        for comp in res.compositions():
            m = res.metrics(r["method"], comp)
            for name in ("base", "rev", "mean", "hm", "worst", "gap"):
                assert float(r[f"{comp}/{name}"]) == pytest.approx(m.value(name), abs=1e-4)
                assert float(r[f"{comp}/{name}_lo"]) == pytest.approx(m.ci[name].low, abs=1e-4)


def test_per_task_tables():
    res = paper_results()
    md = per_task_table(res)
    assert "**95:5**" in md and "**50:50**" in md
    assert "| Method | Handover | Lift laptop |" in md
    row = next(line for line in md.splitlines() if line.startswith("| 3DFA |"))
    assert "**100** / 84" in row  # first block is 95:5: 3DFA beats BiRoAD on handover base
    tex = per_task_table(res, fmt="latex")
    assert r"\underline" not in tex  # only two methods: no second-best mark
    assert r"Take shoes out of box" in tex and tex.count(r"\bottomrule") == 1
    rows = list(csv.DictReader(io.StringIO(per_task_table(res, fmt="tsv")), delimiter="\t"))
    r = next(x for x in rows if x["method"] == "3DFA" and x["composition"] == "95_5")
    assert float(r["lift_laptop/base"]) == 100 and float(r["lift_laptop/rev"]) == 20
    assert float(r["avg/base"]) == pytest.approx(81.25)


def test_second_best_needs_three_methods():
    res = paper_results()
    for task in PAPER_TASKS:
        res.add("ACT", "95_5", task, "base", success_rate=10)
        res.add("ACT", "95_5", task, "reversed", success_rate=5)
    tex = summary_table(res, fmt="latex", show_ci=False)
    assert r"\underline{81.25}" in tex
    md = summary_table(res, show_ci=False)
    assert "–" in next(line for line in md.splitlines() if line.startswith("| ACT |"))  # no 50:50


def test_latex_escaping():
    res = Results()
    res.add("pi_0 & co 100%", "95_5", "t", "base", success_rate=1)
    res.add("pi_0 & co 100%", "95_5", "t", "reversed", success_rate=1)
    tex = summary_table(res, fmt="latex")
    assert r"pi\_0 \& co 100\%" in tex


def test_plot_and_write_report(tmp_path):
    res = paper_results(outcomes=True)
    png = plot_per_task(res, tmp_path / "plot.png")
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    written = write_report(res, tmp_path / "report")
    names = sorted(p.name for p in written)
    assert names == sorted(
        [f"{k}.{e}" for k in ("summary", "per_task") for e in ("md", "tex", "tsv")] + ["per_task.png"]
    )
    assert all(p.stat().st_size > 0 for p in written)
    assert not list((tmp_path / "report").glob(".*tmp*"))  # no temporary files left behind


def test_metrics_are_computed_once_per_group(monkeypatch):
    import biroad.eval.results as results_mod

    calls = []
    real = results_mod.role_metrics
    monkeypatch.setattr(results_mod, "role_metrics", lambda *a, **k: calls.append(1) or real(*a, **k))
    res = paper_results(outcomes=True)
    summary_table(res)
    per_task_table(res)
    assert len(calls) == 4  # 2 methods x 2 compositions
    res.add("new", "95_5", "handover", "base", success_rate=1)  # invalidates
    res.metrics("3DFA", "95_5")
    assert len(calls) == 5
    assert np.isfinite(res.metrics("3DFA", "95_5").mean)
