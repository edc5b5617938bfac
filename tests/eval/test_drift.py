"""Teacher-forced against closed-loop errors on evaluation episodes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from biroad.cli.main import main
from biroad.data import eval_episodes
from biroad.eval.drift import (
    DriftStep,
    closed_loop_drift,
    drift_table,
    expert_handoff,
    first_grasps,
    first_grasps_table,
    first_moves,
    first_moves_table,
    handoff_table,
    offset_binding,
    pointing_offsets,
    pointing_table,
)
from biroad.sim import run_expert
from tests.helpers import ScriptedPolicy


class _Replay(ScriptedPolicy):
    """Replays the expert's keyposes of one episode, in the order ``closed_loop_drift`` asks (per step:
    teacher-forced, then closed loop), every position shifted by ``shift`` (m) along x; with ``flip``, the first
    keypose's right-arm rotation turned a half turn."""

    def __init__(self, keyposes: np.ndarray, shift: float, flip: bool = False) -> None:
        super().__init__()
        self.keyposes, self.shift, self.calls = keyposes.copy(), shift, 0
        if flip:  # (a, b, c, d) -> (-d, c, -b, a): a quaternion whose dot with the first is 0, i.e. 180 degrees
            a, b, c, d = self.keyposes[0, 1, 3:7]
            self.keyposes[0, 1, 3:7] = (-d, c, -b, a)

    def predict(self, batch, generator=None):
        assert batch["rgb"].shape == (1, 1, 3, 32, 32) and batch["proprio"].shape == (1, 3, 2, 8)
        out = torch.from_numpy(self.keyposes[self.calls // 2].copy())[None, None]  # (1, 1, 2, 8)
        out[..., 0] += self.shift
        self.calls += 1
        return out


@pytest.mark.parametrize("shift", [0.0, 0.01])
def test_drift_separates_prediction_error_from_where_the_arms_went(shift):
    seed = eval_episodes("pick_up_plate", "base", 1)[0]
    expert = run_expert("pick_up_plate", role_config="base", seed=seed)
    rows = closed_loop_drift(_Replay(expert.keyposes, shift), "pick_up_plate", "base", episodes=1)
    assert [r.step for r in rows] == list(range(len(rows))) and rows[0].seed == seed
    for r in rows:
        assert r.teacher_forced_cm == pytest.approx((100 * shift, 100 * shift), abs=1e-6)
        assert r.closed_loop_cm == pytest.approx((100 * shift, 100 * shift), abs=1e-6)
        assert r.nearest_step == r.step and r.nearest_cm == pytest.approx(100 * shift, abs=1e-6)
        assert max(r.teacher_forced_deg + r.closed_loop_deg) < 0.1
    assert rows[0].arm_drift_cm == pytest.approx((0.0, 0.0), abs=1e-6)  # both start at rest
    # the arms go where they are sent: after the first step they are off the expert's path by the shift
    assert rows[1].arm_drift_cm == pytest.approx((100 * shift, 100 * shift), abs=0.3)
    if shift == 0.0:
        assert len(rows) == len(expert.keyposes)  # the replayed expert finishes the episode
    # the replayed expert's grasps take (a 1 cm shift is within the plate's rim)
    assert all(r.holding == r.expert_holding for r in rows) and any(any(r.expert_holding) for r in rows)
    table = drift_table(rows)
    row0 = f"| k0 | 1 | {100 * shift:.1f} / 0° | {100 * shift:.1f} / 0° | 0.0 | k0 ({100 * shift:.1f}) | 1 / 1 |"
    assert "pick_up_plate / base" in table and row0 in table


def test_drift_shows_a_keypose_right_in_position_and_turned_half_a_turn():
    seed = eval_episodes("pick_up_plate", "base", 1)[0]
    expert = run_expert("pick_up_plate", role_config="base", seed=seed)
    rows = closed_loop_drift(_Replay(expert.keyposes, 0.0, flip=True), "pick_up_plate", "base", episodes=1)
    first = rows[0]
    assert first.teacher_forced_cm == pytest.approx((0.0, 0.0), abs=1e-6) == first.closed_loop_cm
    assert first.teacher_forced_deg == pytest.approx((0.0, 180.0), abs=0.1) == first.closed_loop_deg
    assert next(x for x in drift_table(rows).splitlines() if x.startswith("| k0 |")).startswith(
        "| k0 | 1 | 0.0 / 180° | 0.0 / 180° |"
    )


def test_drift_shows_the_step_whose_grasp_did_not_take():
    seed = eval_episodes("pick_up_plate", "base", 1)[0]
    expert = run_expert("pick_up_plate", role_config="base", seed=seed)
    rows = closed_loop_drift(_Replay(expert.keyposes, 0.0), "pick_up_plate", "base", episodes=1)
    grasp = next(r.step for r in rows if any(r.expert_holding))  # the first step after which the expert holds
    high = expert.keyposes.copy()
    high[grasp:, :, 2] += 0.10  # from the grasp on, every keypose 10 cm higher: the gripper closes in the air
    rows = closed_loop_drift(_Replay(high, 0.0), "pick_up_plate", "base", episodes=1)
    assert all(r.holding == r.expert_holding for r in rows[:grasp])
    assert rows[grasp].expert_holding != rows[grasp].holding == (False, False)
    line = next(x for x in drift_table(rows).splitlines() if x.startswith(f"| k{grasp} |"))
    assert line.endswith("| 0 / 1 |")


def test_drift_names_the_expert_step_a_lagging_closed_loop_is_at():
    seed = eval_episodes("pick_up_plate", "base", 1)[0]
    expert = run_expert("pick_up_plate", role_config="base", seed=seed)
    lagging = np.concatenate([expert.keyposes[:1], expert.keyposes])  # repeats the first keypose, then follows
    rows = closed_loop_drift(_Replay(lagging, 0.0), "pick_up_plate", "base", episodes=1)
    assert rows[0].nearest_step == 0 and rows[1].nearest_step == 0 and rows[1].nearest_cm == pytest.approx(0, abs=1e-6)
    assert rows[2].nearest_step == 1  # one step behind the expert from here on
    k1 = next(line for line in drift_table(rows).splitlines() if line.startswith("| k1 |"))
    assert k1.endswith("| k0 (0.0) | 1 / 1 |")


def test_drift_cli_on_a_checkpoint_writes_json_and_never_overwrites(tiny_run, tmp_path, capsys):
    run = tiny_run
    out = tmp_path / "drift.json"
    args = ["drift", str(run), "--tasks", "handover", "--configs", "base", "--episodes", "1", "--max-steps", "3"]
    assert main([*args, "--out", str(out)]) == 0
    assert "handover / base" in capsys.readouterr().out
    rows = json.loads(out.read_text())
    assert 1 <= len(rows) <= 3 and all(len(r["closed_loop_cm"]) == 2 for r in rows)
    assert main([*args, "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err


def test_drift_leaves_out_an_episode_the_expert_fails_and_says_so(monkeypatch):
    import dataclasses

    import biroad.sim

    first, second = eval_episodes("pick_up_plate", "base", 2)
    real = biroad.sim.run_expert

    def failing_first(task, *, role_config, seed, env=None):
        result = real(task, role_config=role_config, seed=seed, env=env)
        return dataclasses.replace(result, success=False) if seed == first else result

    monkeypatch.setattr(biroad.sim, "run_expert", failing_first)
    replay = _Replay(real("pick_up_plate", role_config="base", seed=second).keyposes, 0.0)
    with pytest.warns(UserWarning, match=f"seed {first}: the expert fails"):
        rows = closed_loop_drift(replay, "pick_up_plate", "base", episodes=2)
    assert {r.seed for r in rows} == {second}
    assert "pick_up_plate / base: 1 episode(s)" in drift_table(rows)


class _Stay(ScriptedPolicy):
    """Commands each arm to stay where it is, gripper as it is: a policy that never does anything."""

    def predict(self, batch, generator=None):
        return batch["proprio"][:, -1:].clone()  # (1, 1, 2, 8)


@pytest.mark.slow
def test_handoff_succeeds_only_once_the_expert_has_played_every_keypose_a_policy_cannot():
    seeds = [int(s) for s in eval_episodes("pick_up_plate", "base", 2)]
    n = len(run_expert("pick_up_plate", role_config="base", seed=seeds[0]).keyposes)
    ks = [0, n - 1, n, n + 5]
    rows = expert_handoff(_Stay(), "pick_up_plate", "base", expert_steps=ks, episodes=2)
    assert [r.expert_steps for r in rows] == ks and all(list(r.seeds) == seeds for r in rows)
    by_k = {r.expert_steps: r.successes for r in rows}
    # the policy that stays put finishes nothing: only the expert's last keypose completes the task
    assert by_k[0] == (False, False) and by_k[n - 1] == (False, False)
    assert by_k[n] == (True, True) and by_k[n + 5] == (True, True)  # past its length: the whole expert
    assert expert_handoff(_Stay(), "pick_up_plate", "base", expert_steps=ks, episodes=2) == rows  # deterministic
    table = handoff_table(rows)
    assert f"| {n} | 2 / 2 (100%) |" in table and "| 0 | 0 / 2 (0%) |" in table


@pytest.mark.parametrize("ks", [[], [-1], [2, 2]])
def test_handoff_refuses_expert_steps_that_are_not_distinct_counts(ks):
    with pytest.raises(ValueError, match="distinct keypose counts"):
        expert_handoff(_Stay(), "pick_up_plate", "base", expert_steps=ks, episodes=1)


def test_handoff_cli_on_a_checkpoint_writes_json_and_never_overwrites(tiny_run, tmp_path, capsys, monkeypatch):
    threads = []
    monkeypatch.setattr(torch, "set_num_threads", threads.append)  # the evaluation's workers run one thread
    out = tmp_path / "handoff.json"
    args = ["handoff", str(tiny_run), "--tasks", "handover", "--configs", "base", "--episodes", "1"]
    assert main([*args, "--expert-steps", "0", "99", "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert "handover: success when the expert plays the first k keyposes" in table
    assert "| 99 | 1 / 1 (100%) |" in table  # the whole expert
    rows = json.loads(out.read_text())
    assert [r["expert_steps"] for r in rows] == [0, 99] and rows[1]["successes"] == [True]
    assert threads == [1]
    assert main([*args, "--expert-steps", "0", "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err


@pytest.mark.parametrize("swap", [False, True])
def test_first_moves_tell_an_arm_that_takes_the_other_arms_part(swap):
    seed = eval_episodes("pick_up_plate", "reversed", 1)[0]
    first = run_expert("pick_up_plate", role_config="reversed", seed=seed).keyposes[0]
    sent = first[::-1] if swap else first  # each arm sent to the other's first target, or to its own
    (row,) = first_moves(_Replay(sent[None], 0.0), "pick_up_plate", "reversed", episodes=1)
    apart = float(np.linalg.norm(first[0, :3] - first[1, :3]) * 100)
    assert row.seed == seed and row.targets_apart_cm == pytest.approx(apart) and apart > 10
    own, other = ((apart, apart), (0.0, 0.0)) if swap else ((0.0, 0.0), (apart, apart))
    assert row.own_cm == pytest.approx(own, abs=1e-6) and row.other_cm == pytest.approx(other, abs=1e-6)
    assert row.takes_other_part == (swap, swap) and row.to_dict()["takes_other_part"] == (swap, swap)
    table = first_moves_table([row])
    n = int(swap)
    assert f"| pick_up_plate / reversed | 1 | {own[0]:.1f} / {other[0]:.1f} |" in table
    assert table.splitlines()[2].endswith(f"| {apart:.1f} | {n} / 1 | {n} / 1 |")


def test_roles_cli_on_a_checkpoint_writes_json_and_never_overwrites(tiny_run, tmp_path, capsys):
    out = tmp_path / "roles.json"
    args = ["roles", str(tiny_run), "--tasks", "handover", "--episodes", "2", "--out", str(out)]
    assert main(args) == 0
    table = capsys.readouterr().out
    assert "| handover / base | 2 |" in table and "| handover / reversed | 2 |" in table
    rows = json.loads(out.read_text())
    assert [r["role_config"] for r in rows] == ["base", "base", "reversed", "reversed"]
    assert all(len(r["own_cm"]) == 2 and len(r["takes_other_part"]) == 2 for r in rows)
    assert main(args) == 2 and "--overwrite" in capsys.readouterr().err


class _Play(ScriptedPolicy):
    """Plays the expert's keyposes of one episode one a step (then holds the last), each arm's positions moved by
    its row of ``shift`` (m)."""

    def __init__(self, keyposes: np.ndarray, shift) -> None:
        super().__init__()
        self.keyposes, self.shift, self.calls = keyposes, torch.tensor(shift, dtype=torch.float64), 0

    def predict(self, batch, generator=None):
        out = torch.from_numpy(self.keyposes[min(self.calls, len(self.keyposes) - 1)].copy())[None, None]
        out[..., :3] += self.shift
        self.calls += 1
        return out


@pytest.mark.parametrize("miss", [False, True])
def test_first_grasps_measure_where_an_arm_closes_and_whether_it_took(miss):
    seed = eval_episodes("pick_up_plate", "reversed", 1)[0]
    expert = run_expert("pick_up_plate", role_config="reversed", seed=seed)
    shift = [[0.0, -0.08 if miss else 0.0, 0.0], [0.0, 0.0, 0.0]]  # the lifting (left) arm 8 cm off the rim
    (row,) = first_grasps(_Play(expert.keyposes, shift), "pick_up_plate", "reversed", episodes=1)
    closes = next(k for k, a in enumerate(expert.keyposes) if a[0, 7] < 0.5)
    assert row.seed == seed and row.step[0] == row.expert_step[0] == closes
    # the right arm is sent closed from the start but never holds anything: no grasp to compare with
    assert row.step[1] == 0 and row.expert_step[1] is None and row.offset_cm[1] is None
    assert row.offset_cm[0] == pytest.approx((0.0, -8.0 if miss else 0.0, 0.0), abs=1e-6)
    assert row.holds == (not miss, False) and row.grasps_took is (not miss) and row.success is (not miss)
    assert row.failure_reason == ("timeout" if miss else None)
    assert row.to_dict()["distance_cm"] == pytest.approx((8.0 if miss else 0.0, None))
    table = first_grasps_table([row])
    took = "0 / 0 | 0 / 1" if miss else "1 / 1 | 0 / 0"
    held = 0 if miss else 1
    assert f"| pick_up_plate / reversed | 1 | 1 / {held} | +0.0, {-8.0 if miss else 0.0:+.1f}, +0.0 / " in table
    assert table.splitlines()[2].endswith(f"| 1 / 0 | — | {took} |")


def test_grasps_cli_on_a_checkpoint_writes_json_and_never_overwrites(tiny_run, tmp_path, capsys):
    out = tmp_path / "grasps.json"
    args = ["grasps", str(tiny_run), "--tasks", "handover", "--configs", "reversed", "--episodes", "1"]
    assert main([*args, "--max-steps", "3", "--out", str(out)]) == 0
    assert "| handover / reversed | 1 |" in capsys.readouterr().out
    (row,) = json.loads(out.read_text())
    assert row["seed"] == eval_episodes("handover", "reversed", 1)[0] and len(row["holds"]) == 2
    assert row["expert_step"][0] is not None and row["expert_step"][1] is not None  # both arms hold the item
    assert main([*args, "--max-steps", "3", "--out", str(out)]) == 2 and "--overwrite" in capsys.readouterr().err


def test_pointing_splits_each_position_into_anchor_and_offset_in_both_predictions():
    from biroad.policies import make_policy
    from tests.helpers import INSTRUCTIONS, fitted

    torch.manual_seed(0)
    policy = make_policy("flow_actor", "debug", instructions=INSTRUCTIONS, position_anchor=True, image_size=32)
    policy = fitted(policy).eval()
    rows = closed_loop_drift(policy, "handover", "reversed", episodes=1, max_steps=2)
    assert [r.step for r in rows] == [0, 1]
    for r in rows:
        for mode in ("teacher_forced", "closed_loop"):
            anchor, offset = getattr(r, f"{mode}_anchor_cm"), getattr(r, f"{mode}_offset_cm")
            # anchor - keypose + offset is the prediction's error, whose length the row gives
            error = np.add(anchor, offset)
            assert np.linalg.norm(error, axis=-1) == pytest.approx(getattr(r, f"{mode}_cm"), abs=1e-3)
    np.testing.assert_allclose(rows[0].closed_loop_offset_cm, rows[0].teacher_forced_offset_cm, atol=1e-4)  # one obs
    assert policy._pointing is None
    expert = run_expert("handover", role_config="base", seed=eval_episodes("handover", "base", 1)[0])
    scripted = closed_loop_drift(_Replay(expert.keyposes, 0.0), "handover", "base", episodes=1, max_steps=1)
    assert scripted[0].closed_loop_anchor_cm is None  # a policy that does not point: nothing to split
    assert "does not point" in pointing_table(scripted)


def _pointed(rc: str, step: int, offsets: tuple) -> DriftStep:
    zero = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    kw = {f"{m}_{part}": (zero if part == "anchor_cm" else offsets) for m in ("teacher_forced", "closed_loop")
          for part in ("anchor_cm", "offset_cm")}  # fmt: skip
    return DriftStep("sweep_to_dustpan", rc, 1, step, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), **kw)


def test_offset_binding_tells_an_arms_own_offset_from_its_roles_mirrored():
    base = _pointed("base", 0, ((1.0, 2.0, 0.0), (0.0, -5.0, 3.0)))
    # reversed: the left arm adds the right arm's base offset mirrored (its role's), the right arm its own
    rev = _pointed("reversed", 0, ((0.0, 5.0, 3.0), (0.0, -5.0, 3.0)))
    alike = _pointed("base", 1, ((0.0, 1.0, 0.0), (0.0, -1.5, 0.0)))  # mirrored, 0.5 cm apart: no answer
    rev_alike = _pointed("reversed", 1, ((0.0, 1.0, 0.0), (0.0, -1.0, 0.0)))
    binding = offset_binding(pointing_offsets([base, rev, alike, rev_alike]))
    apart = float(np.linalg.norm(np.subtract((1.0, 2.0, 0.0), (0.0, 5.0, 3.0))))
    assert binding["sweep_to_dustpan", "closed_loop", 0, 0] == pytest.approx((apart, 1.0))
    assert binding["sweep_to_dustpan", "closed_loop", 0, 1] == pytest.approx((apart, 0.0))
    assert binding["sweep_to_dustpan", "teacher_forced", 1, 0] == pytest.approx((0.5, None))
    table = pointing_table([base, rev, alike, rev_alike])
    assert "| sweep_to_dustpan | k0 | left | 4.4 | 1.00 | 1.00 |" in table
    assert "| sweep_to_dustpan | k1 | right | 0.5 | — | — |" in table


def test_pointing_cli_on_a_checkpoint_writes_json_and_never_overwrites(tiny_run, tmp_path, capsys):
    out = tmp_path / "pointing.json"
    args = ["pointing", str(tiny_run), "--tasks", "handover", "--episodes", "1", "--max-steps", "1"]
    assert main([*args, "--out", str(out)]) == 0
    assert "does not point" in capsys.readouterr().out  # the debug preset does not
    assert [r["closed_loop_offset_cm"] for r in json.loads(out.read_text())] == [None, None]
    assert main([*args, "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
