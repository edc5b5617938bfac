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
