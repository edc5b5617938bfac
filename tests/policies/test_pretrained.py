"""Shipped pretrained checkpoints: each loads strictly and predicts; a lab's own set works the same way."""

from __future__ import annotations

import json

import pytest
import torch

from biroad.policies import list_pretrained, load_pretrained
from biroad.policies.checkpoint import load_policy, resolve_checkpoint
from biroad.policies.pretrained import PretrainedError, pretrained_entry, write_pretrained
from tests.helpers import synthetic_batch

SHIPPED = list_pretrained()


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_checkpoint_loads_strictly_and_predicts(name):
    entry = pretrained_entry(name)
    for field in ("method", "composition", "seed", "steps", "commit", "pool", "validation", "full_run", "sha256"):
        assert field in entry, f"{name}: the manifest lacks {field!r}"
    policy = load_pretrained(name).eval()
    with torch.no_grad():
        out = policy.predict(synthetic_batch(policy))
    assert out.shape[-2:] == (2, 8) and torch.isfinite(out).all()


@pytest.fixture()
def own_set(tiny_run, tmp_path, monkeypatch):
    """A set of one: the tiny training run, shipped into a folder named by BIROAD_PRETRAINED_DIR."""
    monkeypatch.setenv("BIROAD_PRETRAINED_DIR", str(tmp_path / "set"))
    write_pretrained(tiny_run, "tiny", {"method": "3DFA", "composition": "3_3", "full_run": {}})
    return tmp_path / "set"


def test_a_shipped_checkpoint_is_the_run_it_came_from(own_set, tiny_run):
    assert list_pretrained() == ["tiny"]
    shipped, original = load_pretrained("tiny"), load_policy(tiny_run)
    assert shipped.config == original.config
    for (k, a), (_, b) in zip(shipped.state_dict().items(), original.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    assert resolve_checkpoint("pretrained:tiny") == own_set / "tiny"  # what biroad eval pretrained:NAME takes
    manifest = json.loads((own_set / "manifest.json").read_text())
    assert set(manifest["models"]["tiny"]["sha256"]) == {"policy.json", "model.safetensors", "meta.json"}


def test_unknown_damaged_and_repeated_names_are_refused(own_set, tiny_run):
    with pytest.raises(PretrainedError, match=r"no pretrained checkpoint 'nope'; known: tiny"):
        load_pretrained("nope")
    with pytest.raises(FileExistsError, match="already exists"):
        write_pretrained(tiny_run, "tiny", {})
    weights = own_set / "tiny" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:-1] + b"\0")
    with pytest.raises(PretrainedError, match="sha256"):
        load_pretrained("tiny")


@pytest.mark.slow
def test_biroad_eval_takes_a_pretrained_name(own_set, tmp_path):
    from biroad.cli.main import main

    assert main(["eval", "pretrained:tiny", "--out", str(tmp_path / "ev"), "--episodes", "1", "--workers", "1",
                 "--max-steps", "2", "--no-progress"]) == 0  # fmt: skip
    setup = json.loads((tmp_path / "ev" / "eval.json").read_text())
    assert setup["checkpoint"] == str((own_set / "tiny").resolve())


def test_bench_quick_without_a_shipped_set_says_how_to_train_instead(tmp_path, monkeypatch, capsys):
    from biroad.bench import run_pretrained
    from biroad.cli.main import main

    monkeypatch.setenv("BIROAD_PRETRAINED_DIR", str(tmp_path / "empty"))
    with pytest.raises(PretrainedError, match=r"no pretrained checkpoints are shipped.*bench quick --train"):
        run_pretrained(tmp_path / "bench")
    assert main(["bench", "main-flow", "--train", "--root", str(tmp_path / "bench")]) != 0
    assert "--train is for `biroad bench quick` only" in capsys.readouterr().err
    assert not (tmp_path / "bench").exists()


@pytest.mark.slow
def test_bench_quick_evaluates_the_shipped_set_against_its_full_run(tiny_run, tmp_path, monkeypatch, capsys):
    from biroad.bench import run_pretrained

    monkeypatch.setenv("BIROAD_PRETRAINED_DIR", str(tmp_path / "set"))
    full = {"handover": {"base": [1, 2], "reversed": [0, 2]}}
    outcomes = {"handover": {"base": "10", "reversed": "00"}}
    write_pretrained(tiny_run, "tiny", {"method": "3DFA", "composition": "3_3", "seed": 0, "steps": 2,
                                        "commit": "abc", "full_run": full, "full_run_outcomes": outcomes})  # fmt: skip
    sample, reference = run_pretrained(tmp_path / "bench", episodes=1, workers=1, max_steps=2)
    out = capsys.readouterr().out
    assert "The shipped models on 1 + 1 held-out episodes" in out and "full runs (2 + 2 per family" in out
    assert "| 3DFA |" in out and "match the full run's on" in out and "of 2 episodes" in out
    assert [(r.task, r.role_config, len(r.episodes)) for r in sample.records] == [
        ("handover", "base", 1),
        ("handover", "reversed", 1),
    ]
    assert {(r.role_config, tuple(r.outcomes)) for r in reference.records} == {
        ("base", (True, False)),
        ("reversed", (False, False)),
    }
    folder = next((tmp_path / "bench" / "quick" / "pretrained").glob("tiny-*"))
    played = (folder / "episodes.jsonl").read_bytes()
    run_pretrained(tmp_path / "bench", episodes=1, workers=1, max_steps=2, progress=False)  # only renders
    assert (folder / "episodes.jsonl").read_bytes() == played
