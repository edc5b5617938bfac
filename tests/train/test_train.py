"""The trainer: exact resume, checkpoints, refusals, DDP."""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import stat
import subprocess
import sys

import pytest
import torch
from safetensors.torch import load_file, save_file

from biroad._io import default_mode
from biroad.data import store_path
from biroad.train import CheckpointError, TrainConfig, load_policy, train
from biroad.train.checkpoint import resolve_checkpoint
from biroad.train.trainer import method_label


def cfg(tiny_store, out, **kw) -> TrainConfig:
    base = dict(
        data=str(store_path(tiny_store, "train")),
        val=str(store_path(tiny_store, "val")),
        out=str(out),
        preset="debug",
        composition="3_2",
        steps=3,
        batch_size=4,
        val_every=2,
        ckpt_every=2,
        log_every=1,
        progress=False,
        policy_overrides={"biroad": "biroad"},
    )
    base.update(kw)
    return TrainConfig(**base)


def weights(run) -> dict[str, torch.Tensor]:
    return load_file(str(resolve_checkpoint(run / "last.json") / "model.safetensors"))


def test_two_steps_then_resume_equals_three_steps_straight(tiny_store, tmp_path):
    straight = train(cfg(tiny_store, tmp_path / "a", steps=3))
    train(cfg(tiny_store, tmp_path / "b", steps=2, schedule_steps=3))  # as if stopped after 2 of 3 steps
    resumed = train(cfg(tiny_store, tmp_path / "b", steps=3), resume=True)
    from biroad._code import code_commit

    code = json.loads((resumed / "config.json").read_text())["code"]  # which code took it on, from which step
    assert code["commit"] == code_commit() and code["resumed"] == [{"step": 2, "commit": code_commit()}]
    wa, wb = weights(straight), weights(resumed)
    assert wa.keys() == wb.keys()
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=0, atol=0, msg=k)
    # the optimiser moved the weights at all
    init = train(cfg(tiny_store, tmp_path / "c", steps=1))
    assert any(not torch.equal(weights(init)[k], wa[k]) for k in wa)


def test_a_run_resumed_in_segments_keeps_its_training_time(tiny_store, tmp_path):
    run = train(cfg(tiny_store, tmp_path / "r", steps=2, schedule_steps=6))  # a session stopped after 2 of 6 steps
    first = json.loads((run / "last.json").read_text())["seconds"]
    train(cfg(tiny_store, run, steps=4, schedule_steps=6), resume=True)
    last = json.loads((run / "last.json").read_text())
    ckpt = resolve_checkpoint(run / "last.json")
    assert last["seconds"] > first > 0 and json.loads((ckpt / "meta.json").read_text())["seconds"] == last["seconds"]
    seconds = [json.loads(x)["seconds"] for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert seconds == sorted(seconds) and seconds[-1] <= last["seconds"]  # counted on across the resume
    # a checkpoint from before runs kept their time: resumed, the run's time is unknown rather than undercounted
    meta = json.loads((ckpt / "meta.json").read_text())
    del meta["seconds"]
    (ckpt / "meta.json").write_text(json.dumps(meta))
    train(cfg(tiny_store, run, steps=6), resume=True)
    assert "seconds" not in json.loads((run / "last.json").read_text())


def test_run_folder_layout_metrics_and_best(tiny_store, tmp_path):
    run = train(cfg(tiny_store, tmp_path / "r", steps=4))
    best = json.loads((run / "best.json").read_text())
    assert "val/pos_acc_1cm" in best and (run / best["path"] / "policy.json").is_file()
    assert json.loads((run / "last.json").read_text())["step"] == 4
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert any("val/pos_acc_1cm" in x for x in lines) and any("train/loss" in x for x in lines)
    assert list((run / "tb").iterdir())  # tensorboard events
    config = json.loads((run / "config.json").read_text())
    assert config["method"] == "3DFA + BiRoAD" and config["dataset"]["episodes"] == 5
    ckpt = run / best["path"]  # readable like any folder the user makes, not private like a temporary one
    assert stat.S_IMODE(ckpt.stat().st_mode) == default_mode(directory=True)
    assert stat.S_IMODE((run / "best.json").stat().st_mode) == default_mode()


def test_never_overwrites_and_refuses_other_settings(tiny_store, tmp_path):
    train(cfg(tiny_store, tmp_path / "r", steps=2))
    with pytest.raises(FileExistsError, match="--resume"):
        train(cfg(tiny_store, tmp_path / "r", steps=2))
    with pytest.raises(ValueError, match="composition: run has '3_2', asked for '2_2'"):
        train(cfg(tiny_store, tmp_path / "r", steps=3, composition="2_2"), resume=True)
    with pytest.raises(FileNotFoundError, match="nothing to resume"):
        train(cfg(tiny_store, tmp_path / "new", steps=2), resume=True)


@pytest.mark.skipif(sys.platform == "win32", reason="the run folder's lock is fcntl's")
def test_a_run_folder_another_process_is_training_is_refused(tiny_store, tmp_path):
    import fcntl

    from biroad.bench import _set_aside_unsaved
    from biroad.train import RunLockedError, check_unlocked

    out = tmp_path / "r"
    out.mkdir()
    with open(out / "train.lock", "w") as held:  # another process's training, as far as the lock can tell
        held.write("pid 12345 on elsewhere since 2026-12-19 22:00:00\n")
        held.flush()
        fcntl.flock(held, fcntl.LOCK_EX)
        with pytest.raises(RunLockedError, match=r"being trained by another process \(pid 12345 on elsewhere"):
            train(cfg(tiny_store, out, steps=2))
        with pytest.raises(RunLockedError, match="stop its process group"):
            check_unlocked(out)
        with pytest.raises(RunLockedError):  # a bench does not set it aside as a folder stopped before its save
            _set_aside_unsaved(out)
        assert out.is_dir() and not (out / "config.json").exists()
    train(cfg(tiny_store, out, steps=2))  # the holder gone: trained, and the lock given back when it returns
    check_unlocked(out)
    assert "pid" in (out / "train.lock").read_text()
    train(cfg(tiny_store, out, steps=2), resume=True)  # already trained: nothing to do, the lock given back
    with pytest.raises(FileExistsError):  # a refusal gives the lock back too
        train(cfg(tiny_store, out, steps=2))
    check_unlocked(out)


def test_refuses_a_validation_store_collected_otherwise(tiny_store, tmp_path, monkeypatch):
    from biroad import sim
    from biroad.data import CollectConfig, collect

    monkeypatch.setattr(sim.get_task("handover"), "expert_version", 2)  # as if the task had changed since
    val = CollectConfig(tasks=("handover",), out=tmp_path, val_episodes=1, image_size=32, splits=("val",))
    collect(val, progress=False)
    with pytest.raises(ValueError, match="the handover expert: store has version 2, the training store has version 1"):
        train(cfg(tiny_store, tmp_path / "r", val=str(store_path(tmp_path, "val"))))
    assert not (tmp_path / "r").exists()


@pytest.mark.slow
def test_a_pool_recorded_with_recovery_trains_with_its_own_clean_validation_split(tmp_path):
    from biroad.data import CollectConfig, collect

    pool = CollectConfig(
        tasks=("handover",),
        out=tmp_path / "pool",
        train_episodes=3,
        val_episodes=1,
        image_size=32,
        perturb=0.01,
        push_scale=0.5,
    )
    collect(pool, progress=False)  # the training split is displaced, the validation split is not
    run = train(cfg(tmp_path / "pool", tmp_path / "r", steps=2))
    assert (run / "last.json").is_file() and (run / "best.json").is_file()  # validated on the clean split


def test_checkpoint_round_trip_and_mismatch_refusal(tiny_store, tmp_path):
    run = train(cfg(tiny_store, tmp_path / "r", steps=2))
    ckpt = resolve_checkpoint(run)
    policy = load_policy(run).eval()
    from tests.helpers import synthetic_batch

    batch = synthetic_batch(policy)
    a = policy.predict(batch, generator=torch.Generator().manual_seed(0))
    b = load_policy(ckpt).eval().predict(batch, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(a, b)
    assert policy.config.biroad == "biroad" and policy.config.cameras == ("front", "wrist_left", "wrist_right")

    # a config that does not fit the weights
    spec = json.loads((ckpt / "policy.json").read_text())
    spec["config"]["embedding_dim"] = 48
    (ckpt / "policy.json").write_text(json.dumps(spec))
    with pytest.raises(CheckpointError, match="shape mismatch"):
        load_policy(ckpt)
    spec["config"]["embedding_dim"] = 24
    spec["config"]["biroad"] = None
    (ckpt / "policy.json").write_text(json.dumps(spec))
    with pytest.raises(CheckpointError, match="unexpected .*biroad"):
        load_policy(ckpt)
    spec["config"]["biroad"] = "biroad"
    spec["config"]["colour_jitter"] = 0.3
    (ckpt / "policy.json").write_text(json.dumps(spec))
    with pytest.raises(CheckpointError, match="no fields \\['colour_jitter'\\]"):
        load_policy(ckpt)
    del spec["config"]["colour_jitter"]
    (ckpt / "policy.json").write_text(json.dumps(spec))
    state = load_file(str(ckpt / "model.safetensors"))
    state.pop("pos_out.2.weight")
    save_file(state, str(ckpt / "model.safetensors"))
    with pytest.raises(CheckpointError, match="missing \\['pos_out.2.weight'\\]"):
        load_policy(ckpt)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_policy(tmp_path / "nowhere")


def test_method_labels():
    from biroad.policies import make_policy

    t = TrainConfig(data="x", out="y")
    lab = lambda **kw: method_label("flow_actor", make_policy("flow_actor", "debug", **kw).config, t)  # noqa: E731
    assert lab() == "3DFA"
    assert lab(biroad="biroad") == "3DFA + BiRoAD"
    assert lab(biroad="biroad", biroad_placement="late") == "3DFA + BiRoAD (late)"
    assert lab(biroad="biroad", biroad_mode="direct") == "3DFA + BiRoAD (direct)"
    assert lab(biroad="paired_mlp") == "3DFA + Param.-matched MLP (full)"
    aug = TrainConfig(data="x", out="y", augment="arm_swap", oversample=True)
    assert method_label("flow_actor", make_policy("flow_actor", "debug").config, aug) == (
        "3DFA + arm-swap augmentation + minority oversampling"
    )


@pytest.mark.slow
def test_ddp_two_processes_with_torchrun(tiny_store, tmp_path):
    out = tmp_path / "ddp"
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--master_port",
        str(port),
        "-m",
        "biroad.cli.main",
        "train",
        "--data",
        str(store_path(tiny_store, "train")),
        "--val",
        str(store_path(tiny_store, "val")),
        "--out",
        str(out),
        "--preset",
        "debug",
        "--composition",
        "3_2",
        "--steps",
        "2",
        "--batch-size",
        "2",
        "--val-every",
        "2",
        "--no-progress",
        "--device",
        "cpu",
        "--biroad",
        "biroad",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads((out / "last.json").read_text())["step"] == 2
    load_policy(out)


@pytest.mark.slow
def test_channels_last_trains_saves_and_resumes(tiny_store, tmp_path):
    """A speed option changes rounding, not the run: it trains, saves contiguous weights and resumes (also without
    the option, which a run's config may not mention: runs before the field)."""
    cfg = TrainConfig(data=str(store_path(tiny_store, "train")), out=str(tmp_path / "r"), preset="debug",
                      composition="3_3", steps=2, batch_size=4, progress=False, channels_last=True)  # fmt: skip
    run = train(cfg)
    assert load_policy(run) is not None
    train(dataclasses.replace(cfg, steps=4, schedule_steps=2, channels_last=False), resume=True)
    assert json.loads((run / "last.json").read_text())["step"] == 4
