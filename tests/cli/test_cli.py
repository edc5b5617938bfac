"""Tests of the ``biroad`` command line."""

from __future__ import annotations

import inspect
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from biroad import __version__
from biroad.cli.main import main
from tests.helpers import paper_results


def test_console_script_is_installed():
    # the script sits next to the interpreter of the environment biroad is installed in
    exe = shutil.which("biroad", path=str(Path(sys.executable).parent))
    assert exe is not None, f"no 'biroad' console script beside {sys.executable}; is biroad installed?"
    out = subprocess.run([exe, "--version"], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == f"biroad {__version__}"


def test_python_dash_m():
    out = subprocess.run([sys.executable, "-m", "biroad", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "report" in out.stdout


def test_report_prints_and_writes(tmp_path, capsys):
    path = paper_results(outcomes=True).save(tmp_path / "results.json")
    assert main(["report", str(path), "--out", str(tmp_path / "out")]) == 0
    captured = capsys.readouterr()
    assert "81.25 [" in captured.out and "| Method | Handover |" in captured.out
    assert (tmp_path / "out" / "summary.tex").is_file()
    assert (tmp_path / "out" / "per_task.png").is_file()
    assert main(["report", str(path), "--format", "latex", "--no-ci"]) == 0
    assert r"\toprule" in capsys.readouterr().out


def test_report_says_when_its_parts_come_from_different_pools(tmp_path, capsys):
    whole = paper_results(outcomes=True)
    paths = []
    for i, comp in enumerate(whole.compositions()):
        part = type(whole)([r for r in whole.records if r.composition == comp])
        for rec in part.records:
            rec.meta["bench"] = {"pool": {"train": str(i) * 64}}  # collected apart
        paths.append(part.save(tmp_path / f"part_{comp}.json"))
    assert main(["report", *map(str, paths)]) == 0
    assert f"note: these records come from 2 training pools ({'0' * 12}, {'1' * 12})" in capsys.readouterr().err
    assert main(["report", str(paths[0])]) == 0
    assert "note:" not in capsys.readouterr().err  # one pool: nothing to say


def test_report_sets_two_studies_of_the_same_methods_side_by_side_with_a_tag(tmp_path, capsys):
    results = paper_results(outcomes=True)
    a, b = results.save(tmp_path / "a.json"), results.save(tmp_path / "b.json")
    assert main(["report", str(a), str(b)]) == 0  # the same records twice: taken once
    assert main(["report", str(a)]) == 0
    outs = capsys.readouterr().out
    assert outs[: len(outs) // 2] == outs[len(outs) // 2 :]
    method = results.methods()[0]
    args = ["report", str(a), str(b), "--tag", str(b), "longer", "--paired", method, f"{method} [longer]"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert f"| {method} [longer] |" in out and f"| {method} [longer] − {method} |" in out
    assert "+0.00 [+0.0, +0.0]" in out  # the same episodes: no difference
    # the files may come after the options too
    assert main(["report", str(a), "--tag", str(b), "longer", str(b), "--paired", method, f"{method} [longer]"]) == 0
    assert capsys.readouterr().out == out
    # --paired again: every pair's rows in the one table, in the order given
    other = results.methods()[1]
    assert main([*args, "--paired", method, other]) == 0
    both = capsys.readouterr().out
    assert both.index(f"| {method} [longer] − {method} |") < both.index(f"| {other} − {method} |")
    assert both.count("| Paired difference |") == 1
    assert main([*args, "--paired", method, "no such method"]) == 2
    assert "no composition has both" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["report", str(a), "--no-such-option"])
    assert main(["report", str(a), "--tag", str(tmp_path / "other.json"), "x"]) == 2
    assert "not among the results files" in capsys.readouterr().err
    assert main(["report", str(a), str(b), "--tag", str(b), "x", "--tag", str(b), "y"]) == 2
    assert "more than once" in capsys.readouterr().err
    # the file as given elsewhere (./b.json for b.json) is the same file; the records keep their outcomes and meta
    from biroad.eval.results import Results

    both = Results.load_all([a, b], tags={str(b.parent / "." / b.name): "longer"})
    tagged = [r for r in both.records if r.method == f"{method} [longer]"]
    plain = [r for r in results.records if r.method == method]
    assert [(r.episodes, r.meta, r.key[1:]) for r in tagged] == [(r.episodes, r.meta, r.key[1:]) for r in plain]


def test_report_errors_are_clear(tmp_path, capsys):
    assert main(["report", str(tmp_path / "missing.json")]) == 2
    assert "no results file" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    assert main(["report", str(bad)]) == 2
    assert "not valid JSON" in capsys.readouterr().err


def test_collect_passes_its_recovery_options(tmp_path, capsys):
    out = str(tmp_path / "pool")
    assert main(["collect", "--tasks", "handover", "--out", out, "--push-scale", "0.3"]) == 2
    assert "give perturb too" in capsys.readouterr().err
    assert main(["collect", "--tasks", "handover", "--out", out, "--nhist", "0"]) == 2
    assert "nhist is a number of keyposes" in capsys.readouterr().err
    assert not (tmp_path / "pool").exists()  # refused before anything is written


def test_push_scale_takes_a_fraction(tmp_path, capsys, monkeypatch):
    """``--push-scale 1/3`` is the bench's third exactly (``0.3333`` would record another pool)."""
    import biroad.bench
    import biroad.data

    seen = {}

    def fake_collect(cfg, progress=True):
        seen["push_scale"] = cfg.push_scale
        raise SystemExit(0)

    monkeypatch.setattr(biroad.data, "collect", fake_collect)
    out = str(tmp_path / "pool")
    with pytest.raises(SystemExit):
        main(["collect", "--tasks", "handover", "--out", out, "--perturb", "0.015", "--push-scale", "1/3"])
    assert seen["push_scale"] == 1 / 3 == biroad.bench.PUSH
    for bad in ("a/3", "1/0"):
        with pytest.raises(SystemExit) as err:
            main(["collect", "--tasks", "handover", "--out", out, "--perturb", "0.015", "--push-scale", bad])
        assert err.value.code == 2
        assert "a fraction such as 1/3" in capsys.readouterr().err


def test_a_closed_pipe_ends_quietly(tmp_path):
    path = paper_results(outcomes=True).save(tmp_path / "results.json")
    exe = [sys.executable, "-m", "biroad", "report", str(path)]
    proc = subprocess.Popen(exe, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone before the first table is printed (as with `| head` finishing)
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 1
    assert "Traceback" not in err and "BrokenPipeError" not in err, err


def test_defaults_and_choices_come_from_the_library():
    from biroad.bench import run_experiment
    from biroad.cli.main import build_parser
    from biroad.constants import DEFAULT_MAX_STEPS
    from biroad.data.collection import CollectConfig
    from biroad.eval.rollout import EvalConfig
    from biroad.policies.base import list_presets
    from biroad.policies.flow_actor import PLACEMENTS
    from biroad.train import TrainConfig

    parse = build_parser().parse_args
    tr = parse(["train", "--data", "d", "--out", "o"])
    assert (tr.val_every, tr.ckpt_every, tr.workers) == (TrainConfig.val_every, TrainConfig.ckpt_every, 0)
    assert (tr.policy, tr.preset) == (TrainConfig.policy, TrainConfig.preset)
    ev = parse(["eval", "ckpt", "--out", "o"])
    assert (ev.episodes, ev.max_steps) == (EvalConfig.episodes, DEFAULT_MAX_STEPS)
    col = parse(["collect", "--out", "o"])
    assert (col.train_episodes, col.val_episodes, col.nhist) == (
        CollectConfig.train_episodes,
        CollectConfig.val_episodes,
        CollectConfig.nhist,
    )
    be = parse(["bench", "quick"])
    assert be.workers == inspect.signature(run_experiment).parameters["workers"].default
    assert parse(["drift", "ckpt", "--tasks", "handover"]).max_steps == DEFAULT_MAX_STEPS
    for placement in PLACEMENTS:
        assert parse(["train", "--data", "d", "--out", "o", "--placement", placement]).placement == placement
    with pytest.raises(SystemExit):
        parse(["train", "--data", "d", "--out", "o", "--placement", "everywhere"])
    with pytest.raises(SystemExit):
        parse(["train", "--data", "d", "--out", "o", "--preset", "huge"])
    assert set(list_presets()) >= {"debug", "cpu", "paper"}


def test_train_refuses_biroad_options_without_biroad(tmp_path, capsys):
    assert main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "r"), "--placement", "late"]) == 2
    assert "give --biroad biroad" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_bench_part_names_a_method_it_has(tmp_path, capsys):
    assert main(["bench", "main", "--root", str(tmp_path / "R"), "--methods", "dp4", "--compositions", "50_50"]) == 2
    err = capsys.readouterr().err
    assert "main has no method 'dp4'; its methods: dp3, act, peract2" in err
    assert not (tmp_path / "R").exists()  # refused before anything is made
