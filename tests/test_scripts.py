"""The diagnostic scripts under scripts/ run and say what they promise."""

from __future__ import annotations

import importlib
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from biroad.data import store_path

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def _script(name: str):
    """The script ``scripts/<name>.py`` as a module (its functions, without running it)."""
    sys.path.insert(0, str(SCRIPTS))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(SCRIPTS))


def test_one_batch_fits_the_batch_it_sees_again_and_again(tiny_store):
    out = subprocess.run(
        [
            sys.executable,
            str(SCRIPTS / "one_batch.py"),
            "--data",
            str(store_path(tiny_store, "train")),
            "--preset",
            "debug",
            "--composition",
            "3_3",
            "--steps",
            "40",
            "--every",
            "20",
            "--set",
            'biroad="biroad"',
        ],
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    ).stdout
    rows = [json.loads(line) for line in out.splitlines()]
    assert [r["step"] for r in rows] == [1, 20, 40]
    assert rows[-1]["loss"] < rows[0]["loss"]  # the same batch: the loss falls


def test_one_batch_bounds_a_heat_maps_cross_entropy_under_its_augmentation(tiny_store):
    def bounds(*extra: str) -> dict:
        out = subprocess.run(
            [sys.executable, str(SCRIPTS / "one_batch.py"), "--data", str(store_path(tiny_store, "train")),
             "--policy", "peract2", "--preset", "debug", "--composition", "3_3", "--steps", "0",
             "--target-entropy", "30", *extra],
            capture_output=True, text=True, check=True, timeout=600,
        ).stdout  # fmt: skip
        return json.loads(out.splitlines()[0])["target_entropy"]

    moved, still = bounds(), bounds("--set", "aug_translation=0", "aug_yaw=0")
    assert moved["uniform"] == still["uniform"] == pytest.approx(math.log(8**3), abs=1e-4)
    assert 0 <= moved["per_sample"] <= moved["scene_blind"] <= moved["uniform"]
    assert still["per_sample"] == 0 and still["scene_blind"] < moved["scene_blind"]  # unmoved: one voxel a target


def test_swap_follow_compares_each_slot_with_both_arms_targets(tiny_run, tiny_store, tmp_path):
    swap_follow = _script("swap_follow")
    store = str(store_path(tiny_store, "train"))
    result = swap_follow.follow(str(tiny_run), store)
    per = result["families"]["handover"]
    from biroad.data import open_dataset

    rows = open_dataset(store).num_rows
    assert set(per) == {"as is", "swapped"} and per["as is"]["slots"] == per["swapped"]["slots"] == 2 * rows
    for r in per.values():
        assert r["nearer_own"] + r["nearer_other"] == 1.0 and 0.0 <= r["near_neither"] <= 1.0
    assert result == swap_follow.follow(str(tiny_run), store)  # seeded: the same numbers again
    assert "| handover | swapped |" in swap_follow.table(result)
    out = tmp_path / "f.json"
    cmd = [sys.executable, str(SCRIPTS / "swap_follow.py"), str(tiny_run), "--data", store, "--out", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=600)
    assert json.loads(out.read_text())["families"]["handover"]["swapped"] == per["swapped"]
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode != 0 and "exists" in again.stderr  # never over a file


def test_ship_pretrained_records_each_runs_commit(tiny_run, tiny_store, tmp_path):
    import shutil

    from biroad.eval.results import Results

    bench = tmp_path / "R" / "main-flow"
    (bench / "data").mkdir(parents=True)
    (bench / "data" / "train.zarr").symlink_to(store_path(tiny_store, "train"))
    for name in ("a-3_3", "b-3_3"):
        shutil.copytree(tiny_run, bench / "runs" / name)
        res = Results()
        res.add("3DFA", "3_3", "handover", "base", outcomes=[True, False], train_seed=0)
        res.save(bench / "eval" / name / "results.json")
    cmd = [sys.executable, str(SCRIPTS / "ship_pretrained.py"), "--bench", str(tmp_path / "R"), "--out"]
    bad = subprocess.run([*cmd, str(tmp_path / "x"), "--commit", "a-3_3=abc"], capture_output=True, text=True)
    assert bad.returncode == 2 and "RUN=COMMIT for each of a-3_3, b-3_3" in bad.stderr
    assert not (tmp_path / "x").exists()
    subprocess.run([*cmd, str(tmp_path / "set"), "--commit", "a-3_3=abc", "b-3_3=def, resumed on 123"], check=True,
                   capture_output=True, timeout=300)  # fmt: skip
    models = json.loads((tmp_path / "set" / "manifest.json").read_text())["models"]
    assert {k: v["commit"] for k, v in models.items()} == {"a-3_3": "abc", "b-3_3": "def, resumed on 123"}
    assert models["a-3_3"]["full_run"] == {"handover": {"base": [1, 2]}}


def test_first_move_tells_an_arm_that_stays_from_one_that_sets_off(tiny_run, tiny_store, tmp_path, monkeypatch):
    first_move = _script("first_move")
    store = str(store_path(tiny_store, "train"))
    result = first_move.first_moves(str(tiny_run), store)
    per = result["families"]["handover"]
    assert set(per) == {"base", "reversed"} and all(set(arms) == {"left", "right"} for arms in per.values())
    # the expert's first keypose: the giver (left in base, right reversed) sets off for the item, the other stays
    assert per["base"]["left"]["moving"] == per["reversed"]["right"]["moving"] == 3
    assert per["base"]["right"]["moving"] == per["reversed"]["left"]["moving"] == 0
    assert per["base"]["right"]["stays"] is None and per["base"]["right"]["target_to_current_cm"] == 0.0
    assert 0.0 <= per["base"]["left"]["stays"] <= 1.0
    assert result == first_move.first_moves(str(tiny_run), store)  # seeded: the same numbers again

    class Still:  # a policy that keeps both arms where they are
        def eval(self):
            return self

        def predict(self, obs, generator=None):
            return obs["proprio"][:, -1:].float()

    monkeypatch.setattr("biroad.policies.checkpoint.load_policy", lambda path: Still())
    still = first_move.first_moves("still", store)["families"]["handover"]
    assert still["base"]["left"]["stays"] == still["reversed"]["right"]["stays"] == 1.0
    assert still["base"]["left"]["to_current_cm"] == 0.0
    assert "| handover | base | left | 0.0 |" in first_move.table({"families": {"handover": still}})
    assert "heat_near_target" not in still["base"]["left"] and "heat near" not in first_move.table(result)

    class StillHeat(Still):  # ... whose voxel heat maps put all their mass where each arm is
        g, lo, hi = 32, torch.tensor([0.0, -1.0, 0.5]), torch.tensor([1.0, 1.0, 1.5])
        voxel_cells = torch.stack(torch.meshgrid(*[torch.arange(32)] * 3, indexing="ij"), -1).reshape(-1, 3)

        def voxel_of(self, xyz):
            cell = ((xyz - self.lo) / (self.hi - self.lo) * self.g).long().clamp(0, self.g - 1)
            return (cell[..., 0] * self.g + cell[..., 1]) * self.g + cell[..., 2]

        def heatmaps(self, obs):
            at = self.voxel_of(obs["proprio"][:, -1, :, :3].float())[..., None]
            return torch.zeros(len(at), 2, self.g**3).scatter_(-1, at, 1.0)

    monkeypatch.setattr("biroad.policies.checkpoint.load_policy", lambda path: StillHeat())
    heat = first_move.first_moves("still", store)["families"]["handover"]
    assert heat["base"]["left"]["heat_near_current"] == 1.0 and heat["base"]["left"]["heat_near_target"] < 1.0
    assert heat["base"]["right"]["heat_near_target"] is None  # it does not have to move
    assert "| 1.000 |" in first_move.table({"families": {"handover": heat}})
    monkeypatch.undo()

    out = tmp_path / "m.json"
    cmd = [sys.executable, str(SCRIPTS / "first_move.py"), str(tiny_run), "--data", store, "--out", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=600)
    assert json.loads(out.read_text())["families"]["handover"] == json.loads(json.dumps(per))
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode != 0 and "exists" in again.stderr  # never over a file


def test_wrist_turn_turns_each_rotation_to_the_twin_nearer_the_experts():
    from biroad.data import eval_episodes
    from biroad.sim import run_expert
    from tests.helpers import ScriptedPolicy

    wrist_turn = _script("wrist_turn")
    q = np.array([0.3, -0.2, 0.5, 0.7]) / np.linalg.norm([0.3, -0.2, 0.5, 0.7])
    twin = wrist_turn.quat_mul(q, wrist_turn.HALF_TURN)
    assert abs(q @ twin) < 1e-12  # half a turn apart: a quaternion dot of 0
    np.testing.assert_allclose(wrist_turn.quat_mul(q, np.array([0.0, 0.0, 0.0, 1.0])), q)  # the identity
    assert wrist_turn.nearer_twin(q, twin)[1] and not wrist_turn.nearer_twin(q, q)[1]
    np.testing.assert_allclose(abs(wrist_turn.nearer_twin(q, twin)[0] @ twin), 1.0)

    seed = eval_episodes("pick_up_plate", "base", 1)[0]
    expert = run_expert("pick_up_plate", role_config="base", seed=seed)

    class HalfTurned(ScriptedPolicy):  # replays the expert with every wrist turned half a turn
        def reset(self):
            self.calls = 0
            super().reset()

        def predict(self, batch, generator=None):
            keypose = expert.keyposes[min(self.calls, len(expert.keyposes) - 1)].copy()
            for arm in (0, 1):
                keypose[arm, 3:7] = wrist_turn.quat_mul(keypose[arm, 3:7], wrist_turn.HALF_TURN)
            self.calls += 1
            return torch.from_numpy(keypose)[None, None]

    policy = HalfTurned()
    [row] = wrist_turn.wrist_turns(policy, "pick_up_plate", "base", episodes=1)
    assert row["seed"] == seed and row["plain"]["turned"] == 0
    # turned back every step of the expert's path: the expert's own episode, which succeeds
    assert row["turned"]["success"] and row["turned"]["turned"] == 2 * len(expert.keyposes)
    assert "select_action" not in vars(policy) and "reset" not in vars(policy)  # the class's methods again
    assert "| pick_up_plate / base | 1 |" in wrist_turn.table([row])
