"""The branch analysis: probes read a role from antisymmetric features, never from symmetric ones; alpha ratios."""

from __future__ import annotations

import json

import numpy as np
import pytest

from biroad.eval.branches import BranchAnalysis, _probe_accuracy, analyze_branches, branch_tables


def test_a_role_written_into_the_antisymmetric_feature_is_read_and_the_symmetric_one_is_at_chance():
    rng = np.random.default_rng(0)
    cfg = np.repeat([0, 1], 20)  # 20 rows of each configuration
    episodes = np.repeat(np.arange(8), 5)
    u = rng.normal(size=(40, 6)) * 0.1
    u[:, 0] += np.where(cfg == 0, -1.0, 1.0)  # the configuration in one direction of W_A z_A
    roles = np.stack([cfg, 1 - cfg], axis=1)
    assert _probe_accuracy(np.stack([u, -u], axis=1), roles, episodes) == 1.0
    s = rng.normal(size=(40, 6)) + cfg[:, None]  # even a feature that knows the configuration
    assert _probe_accuracy(np.stack([s, s], axis=1), roles, episodes) == 0.5  # one arm right, one wrong


def test_folds_hold_both_configurations_when_a_store_alternates_them():
    # a store commits a family's episodes base, reversed, base, ...: folds of every other episode would be one
    # configuration each, and a feature that knows only the arm (its sign) would score 0% instead of chance
    cfg = np.tile([0, 1], 10).repeat(3)  # 20 episodes of 3 rows, configurations alternating
    episodes = np.arange(20).repeat(3)
    roles = np.stack([cfg, 1 - cfg], axis=1)
    rng = np.random.default_rng(1)
    arm_only = rng.normal(size=(60, 4)) * 0.1 + 1.0  # the same for both configurations
    assert 0.3 <= _probe_accuracy(np.stack([arm_only, -arm_only], axis=1), roles, episodes) <= 0.7
    role = arm_only.copy()
    role[:, 0] += np.where(cfg == 0, -2.0, 2.0)
    assert _probe_accuracy(np.stack([role, -role], axis=1), roles, episodes) == 1.0
    with pytest.raises(ValueError, match="two episodes of each role configuration"):
        _probe_accuracy(np.stack([role, -role], axis=1)[:6], roles[:6], np.array([0, 0, 0, 1, 1, 1]))


@pytest.mark.slow
def test_analyze_branches_of_a_trained_run(tiny_biroad_run, tiny_store, tmp_path, capsys):
    from biroad.cli.main import main
    from biroad.data import open_dataset, store_path

    with pytest.raises(ValueError, match=r"handover in .*val.zarr: a probe needs at least two episodes of each role"):
        analyze_branches(tiny_biroad_run, store_path(tiny_store, "val"))  # 1 + 1 episodes: no held-out half
    val = store_path(tiny_store, "train")  # 3 + 3 episodes (a held-out store in real use)
    a = analyze_branches(tiny_biroad_run, val)
    assert a.rows == open_dataset(val).num_rows and a.modules and set(a.alpha) == {"base", "reversed"}
    assert a.train_seed == json.loads((tiny_biroad_run / "config.json").read_text())["train"]["seed"]
    for cfg in a.alpha.values():
        assert cfg["alpha_s"] >= 0 and cfg["alpha_a"] >= 0 and np.isfinite(list(cfg.values())).all()
    assert a.probes["handover"]["symmetric"] == 0.5 and 0.0 <= a.probes["handover"]["antisymmetric"] <= 1.0
    assert 0.0 <= a.probes["handover"]["difference"] <= 1.0 and set(a.probe_mean) == set(a.probes["handover"])
    table = branch_tables([a])
    assert "| Base-role |" in table and "Antisymmetric features, task average" in table
    assert "Control: input difference" in table
    assert a.step == json.loads((tiny_biroad_run / "best.json").read_text())["step"]  # the run's best checkpoint
    # two checkpoints of one method and composition: a column each, told apart by the seed, then by the step
    later = BranchAnalysis(**{**a.to_json(), "step": a.step + 6000})
    other_seed = BranchAnalysis(**{**a.to_json(), "train_seed": a.train_seed + 1})
    heads = [branch_tables(pair).splitlines()[0] for pair in ([a, later], [a, other_seed])]
    assert f"{a.method}, 3:3, step {a.step:,} α_A" in heads[0] and f"step {a.step + 6000:,} α_A" in heads[0]
    assert f", seed {a.train_seed} α_A" in heads[1] and f", seed {a.train_seed + 1} α_A" in heads[1]
    assert "step" not in heads[1]
    old = BranchAnalysis(**{**a.to_json(), "probes": {"handover": {"symmetric": 0.5, "antisymmetric": 0.9}}})
    old.probe_mean = {"symmetric": 0.5, "antisymmetric": 0.9}  # written before the control probe existed
    assert "90.0% / 50.0% / –" in branch_tables([old])
    assert (
        main(["analyze", "branches", str(tiny_biroad_run), "--data", str(val), "--out", str(tmp_path / "b.json")]) == 0
    )
    assert "| Role-reversed |" in capsys.readouterr().out and (tmp_path / "b.json").is_file()


def test_a_run_without_biroad_is_refused(tiny_run, tiny_store):
    from biroad.data import store_path

    with pytest.raises(ValueError, match="no BiRoAD module"):
        analyze_branches(tiny_run, store_path(tiny_store, "val"))
