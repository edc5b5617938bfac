"""Offline keypose errors: per task, configuration and keypose index."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from biroad.cli.main import main
from biroad.data import open_dataset, store_path
from biroad.eval.offline import keypose_error_table, keypose_errors
from tests.helpers import ScriptedPolicy


class _Oracle(ScriptedPolicy):
    """Predicts the demonstrated keypose, the left arm's position shifted by ``shift`` (m) at keypose ``at``;
    with ``flip``, the right arm's rotation turned a half turn there as well."""

    def __init__(self, shift: float, at: int, flip: bool = False) -> None:
        super().__init__()
        self.shift, self.at, self.flip = shift, at, flip

    def predict(self, batch, generator=None):
        out = batch["action"][:, 0].clone().float()
        at = batch["step"] == self.at
        out[at, 0, 0] += self.shift
        if self.flip:  # (a, b, c, d) -> (-d, c, -b, a): a quaternion whose dot with the first is 0, i.e. 180 degrees
            q = out[at, 1, 3:7]
            out[at, 1, 3:7] = torch.stack([-q[:, 3], q[:, 2], -q[:, 1], q[:, 0]], dim=-1)
        return out[:, None]  # (B, 1, 2, 8)


def test_errors_are_split_by_keypose_index(tiny_store):
    val = open_dataset(store_path(tiny_store, "val"))
    rows = keypose_errors(_Oracle(0.05, at=1), val)
    lengths = {int(e[4]) for e in val.episodes()}
    assert len(lengths) == 1
    (k,) = lengths
    # one row per configuration and keypose index, each counting the store's one episode
    assert [(r.role_config, r.keypose) for r in rows] == [(c, i) for c in ("base", "reversed") for i in range(k)]
    assert all(r.count == 1 and r.task == "handover" for r in rows)
    for r in rows:
        if r.keypose == 1:
            assert r.median_pos_cm == pytest.approx(5.0, abs=1e-3) and r.within_2cm == 0.0
        else:
            assert r.median_pos_cm == pytest.approx(0.0, abs=1e-3) and r.within_2cm == 1.0
        assert r.gripper_acc == 1.0 and r.median_rot_deg < 0.1
    table = keypose_error_table(rows)
    assert "| handover | base | 0.0 / 0° (1.00) | 5.0 / 0° (0.00) |" in table


def test_a_half_turn_right_in_position_shows_in_the_rotation(tiny_store):
    rows = keypose_errors(_Oracle(0.0, at=0, flip=True), open_dataset(store_path(tiny_store, "val")))
    for r in rows:
        assert r.median_pos_cm == pytest.approx(0.0, abs=1e-3)
        assert r.median_rot_deg == (pytest.approx(180.0, abs=0.1) if r.keypose == 0 else pytest.approx(0.0, abs=0.1))
    assert "| handover | base | 0.0 / 180° (1.00) | 0.0 / 0° (1.00) |" in keypose_error_table(rows)


def test_errors_of_a_trained_checkpoint_are_deterministic_and_cli_writes_json(tiny_store, tiny_run, tmp_path, capsys):
    run = tiny_run
    from biroad.policies.checkpoint import load_policy

    val = store_path(tiny_store, "val")
    a = keypose_errors(load_policy(run), val, seed=3)
    b = keypose_errors(load_policy(run), val, seed=3)
    assert a == b and all(np.isfinite(r.median_pos_cm) for r in a)
    out = tmp_path / "errors.json"
    assert main(["keypose-errors", str(run), "--data", str(val), "--seed", "3", "--out", str(out)]) == 0
    assert "| handover | base |" in capsys.readouterr().out
    assert json.loads(out.read_text()) == [r.to_dict() for r in a]
    # an existing file is never replaced silently
    assert main(["keypose-errors", str(run), "--data", str(val), "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main(["keypose-errors", str(run), "--data", str(val), "--tasks", "no_such_task"]) == 2
    assert "no_such_task" in capsys.readouterr().err
    assert torch.is_grad_enabled()
