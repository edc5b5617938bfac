"""Collection, the store, compositions, seeds and the data-level baselines."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest

from biroad import sim
from biroad.data import (
    CollectConfig,
    KeyposeDataset,
    StoreError,
    collect,
    eval_episodes,
    mirror,
    open_dataset,
    parse_composition,
    seed_range,
    store_path,
    swap_arms,
)
from biroad.data.augment import mirror_poses
from biroad.data.seeds import SEED_RANGES, split_of_seed
from biroad.data.store import StoreSettings, row_arrays
from biroad.sim import constants as C
from biroad.sim.env import episode_rng

TASKS = ("handover", "pick_up_plate")
SIZE = 32
ARRAYS = (
    "rgb",
    "depth",
    "intrinsics",
    "extrinsics",
    "proprio",
    "action",
    "task_id",
    "role_config",
    "episode",
    "step",
    "seed",
    "roles",
)


def tiny_config(out: Path, **kw) -> CollectConfig:
    base = {"tasks": TASKS, "out": out, "train_episodes": 3, "val_episodes": 1, "image_size": SIZE}
    base.update(kw)
    return CollectConfig(**base)


@pytest.fixture(scope="module")
def pool(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pool")
    collect(tiny_config(out), progress=False)
    return out


def assert_same_store(a: Path, b: Path) -> None:
    sa, sb = open_dataset(a), open_dataset(b)
    assert sa.manifest.episodes == sb.manifest.episodes
    assert sa.manifest.failures == sb.manifest.failures
    for name in ARRAYS:
        np.testing.assert_array_equal(sa.read(name), sb.read(name), err_msg=name)


# -- seeds --------------------------------------------------------------------------------------


def test_seed_ranges_are_disjoint():
    ranges = [r for by_cfg in SEED_RANGES.values() for r in by_cfg.values()]
    for i, a in enumerate(ranges):
        for b in ranges[i + 1 :]:
            assert a.stop <= b.start or b.stop <= a.start
    assert split_of_seed(seed_range("val", "reversed").start) == ("val", "reversed")


def test_eval_episodes_are_fixed_and_held_out():
    seeds = eval_episodes("handover", "base")
    assert len(seeds) == 50 and seeds == eval_episodes("handover", "base")
    assert all(split_of_seed(s) == ("eval", "base") for s in seeds)
    assert set(seeds).isdisjoint(eval_episodes("handover", "reversed"))
    with pytest.raises(KeyError, match="unknown task"):
        eval_episodes("handoff", "base")
    with pytest.raises(ValueError):
        eval_episodes("handover", "base", n=0)


# -- collection ---------------------------------------------------------------------------------


def test_tiny_collection_round_trips(pool):
    train = open_dataset(store_path(pool, "train"))
    val = open_dataset(store_path(pool, "val"))
    assert train.num_episodes == 3 * 2 * len(TASKS) and val.num_episodes == 1 * 2 * len(TASKS)
    assert train.attrs["schema_version"] == 1 and train.attrs["biroad_version"]
    assert train.attrs["instructions"]["handover"] == sim.get_task("handover").instruction
    # round-robin order, seeds from the split's ranges
    table = train.episodes()
    assert [tuple(r[:2]) for r in table[:4]] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert table[0, 2] == seed_range("train", "base").start and table[1, 2] == seed_range("train", "reversed").start
    assert all(split_of_seed(int(s))[0] == "val" for s in val.episodes()[:, 2])
    # the rows of an episode are exactly the expert's run of that seed
    t, c, seed, start, n = table[3]
    res = sim.run_expert(
        TASKS[t], role_config=C.ROLE_CONFIGS[c], seed=int(seed), cameras=C.DEFAULT_CAMERAS, image_size=SIZE
    )
    assert res.steps == n
    rows = slice(int(start), int(start + n))
    np.testing.assert_allclose(train.read("action", rows)[:, 0], res.keyposes, atol=1e-6)
    np.testing.assert_array_equal(train.read("rgb", rows), np.stack([o[C.RGB] for o in res.observations[:n]]))
    depth = np.stack([o[C.DEPTH] for o in res.observations[:n]])
    np.testing.assert_allclose(train.read("depth", rows).astype(np.float32), depth, rtol=2e-3)
    proprio = train.read("proprio", rows)
    np.testing.assert_allclose(proprio[:, -1], np.stack([o[C.PROPRIO] for o in res.observations[:n]]))
    np.testing.assert_array_equal(proprio[0, 0], proprio[0, -1])  # history padded with the first
    np.testing.assert_array_equal(proprio[2, 0], proprio[0, -1])
    assert (train.read("roles", rows) == [1, 0]).all()  # reversed: the left arm has role 1
    assert (train.read("step", rows) == np.arange(n)).all()


def test_a_longer_history_holds_the_same_states_further_back(pool, tmp_path):
    collect(tiny_config(tmp_path, tasks=("handover",), train_episodes=1, splits=("train",), nhist=5), progress=False)
    long, short = open_dataset(store_path(tmp_path, "train")), open_dataset(store_path(pool, "train"))
    assert long.settings.nhist == 5 and short.settings.nhist == 3
    n = int(long.episodes()[0, 4])
    assert tuple(short.episodes()[0, :3]) == tuple(long.episodes()[0, :3])  # the same episode (handover, base)
    a, b = long.read("proprio", slice(0, n)), short.read("proprio", slice(0, n))
    np.testing.assert_array_equal(a[:, -3:], b)  # the newest three are the short history
    np.testing.assert_array_equal(a[3, :2], a[0, :2])  # before the first keypose: the first state, repeated
    np.testing.assert_array_equal(a[4, 0], a[0, -1])
    np.testing.assert_array_equal(a[n - 1, 0], a[n - 5, -1])
    with pytest.raises(StoreError, match="nhist: store has 5, asked for 3"):
        collect(tiny_config(tmp_path, tasks=("handover",), train_episodes=1, splits=("train",)), progress=False)
    for bad in (0, 2.0, True):
        with pytest.raises(ValueError, match="nhist .* integer >= 1"):
            tiny_config(tmp_path, nhist=bad)


@pytest.mark.slow
def test_same_arrays_whatever_the_worker_count(pool, tmp_path):
    from biroad.data import store_digest

    collect(tiny_config(tmp_path / "w2", workers=2), progress=False)
    for split in ("train", "val"):
        assert_same_store(store_path(pool, split), store_path(tmp_path / "w2", split))
        assert store_digest(store_path(pool, split)) == store_digest(store_path(tmp_path / "w2", split))


def test_a_store_digest_is_its_content_and_is_kept_until_the_store_changes(pool, tmp_path):
    import shutil

    from biroad.data import store_digest

    train = store_path(pool, "train")
    digest = store_digest(train)
    kept = train.with_name(train.name + ".digest.json")
    assert kept.is_file() and json.loads(kept.read_text())["digest"] == digest
    assert store_digest(train) == digest and store_digest(store_path(pool, "val")) != digest
    copy = tmp_path / "copy" / "train.zarr"  # another machine's copy, byte for byte: the same digest
    shutil.copytree(train, copy)
    assert store_digest(copy) == digest
    # a row changed in place (not through collection): the kept digest is not read back, the new one differs
    import zarr

    arr = zarr.open_group(str(copy), mode="r+")["action"]
    arr[0] = arr[0] + 1
    assert store_digest(copy) != digest


def test_a_store_records_the_platforms_that_collected_it(pool, tmp_path, monkeypatch):
    """The same seeds give the same store on one platform; where it was made is recorded beside the content (a
    resume elsewhere adds its platform) and is not part of the digest."""
    import shutil

    from biroad._code import platform_info
    from biroad.data import DemoStore, open_dataset, store_digest

    train = store_path(pool, "train")
    here = platform_info(with_torch=False)  # a pool is simulation alone: torch in the process or not, one platform
    assert open_dataset(train).attrs["platforms"] == [here] and here["simd"] and here["numpy"] and "torch" not in here
    copy = tmp_path / "copy" / "train.zarr"
    shutil.copytree(train, copy)
    elsewhere = {**here, "simd": "SSE3" if here["simd"] != "SSE3" else "AVX2"}  # another SIMD level than this one's
    monkeypatch.setattr("biroad._code.platform_info", lambda with_torch=True: elsewhere)
    settings = open_dataset(copy).settings
    store = DemoStore.create_or_open(copy, settings, {})  # opened to append on another machine
    assert open_dataset(copy).attrs["platforms"] == [here]  # nothing collected there (a finished pool): not listed
    for seed in (10**6, 10**6 + 1):  # two episodes there: listed once
        store.record_failure(task_id=0, role_config=0, seed=seed, reason="test")
    assert open_dataset(copy).attrs["platforms"] == [here, elsewhere]
    import zarr

    other = tmp_path / "other" / "train.zarr"  # the same content, recorded as made elsewhere: the same digest
    shutil.copytree(train, other)
    zarr.open_group(str(other), mode="r+").attrs["platforms"] = [elsewhere]
    assert store_digest(other) == store_digest(train)


@pytest.mark.slow
def test_growing_a_collection_equals_collecting_at_once(pool, tmp_path):
    out = tmp_path / "grow"
    collect(tiny_config(out, train_episodes=1, val_episodes=0, splits=("train",)), progress=False)
    report = collect(tiny_config(out, splits=("train",)), progress=False)
    assert report.new["train"] == 2 * 2 * len(TASKS)
    assert_same_store(store_path(pool, "train"), store_path(out, "train"))
    again = collect(tiny_config(out, splits=("train",)), progress=False)
    assert again.new["train"] == 0  # finished episodes are never redone


@pytest.mark.slow
def test_kill_and_resume_loses_and_duplicates_nothing(pool, tmp_path):
    out = tmp_path / "killed"
    code = (
        "import sys; from pathlib import Path; from biroad.data import CollectConfig, collect;"
        f"collect(CollectConfig(tasks={TASKS!r}, out=Path({str(out)!r}), train_episodes=3, val_episodes=1,"
        f" image_size={SIZE}), progress=False)"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], env={**os.environ, "OMP_NUM_THREADS": "1"})
    manifest = store_path(out, "train") / "manifest" / "zarr.json"
    deadline = time.time() + 900  # a hang guard only: a loaded machine may take minutes to start the workers
    try:
        while time.time() < deadline and proc.poll() is None:  # kill it in the middle of the training split
            if manifest.exists():
                try:
                    if len(json.loads(manifest.read_text())["attributes"]["episodes"]) >= 5:
                        break
                except (json.JSONDecodeError, KeyError):
                    pass
            time.sleep(0.02)
        else:
            pytest.fail(f"the collection did not get going (exit code {proc.poll()})")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    interrupted = open_dataset(store_path(out, "train"))
    assert 5 <= interrupted.num_episodes < 12
    report = collect(tiny_config(out), progress=False)
    assert report.new["train"] == 12 - interrupted.num_episodes
    for split in ("train", "val"):
        assert_same_store(store_path(pool, split), store_path(out, split))


def test_expert_failures_are_skipped_counted_and_recorded(tmp_path, monkeypatch):
    import biroad.data.collection as col

    real = col.run_episode_job
    fail_seed = seed_range("train", "base").start + 1

    def flaky(task, cfg, seed, *rest):
        if seed == fail_seed:
            return False, "timeout: scripted failure for the test"
        return real(task, cfg, seed, *rest)

    monkeypatch.setattr(col, "run_episode_job", flaky)
    cfg = tiny_config(tmp_path, tasks=("handover",), train_episodes=2, splits=("train",))
    report = collect(cfg, progress=False)
    store = open_dataset(store_path(tmp_path, "train"))
    assert report.failures["train"] == 1 and store.manifest.failures == [
        (0, 0, fail_seed, "timeout: scripted failure for the test")
    ]
    base_seeds = store.episodes("handover", 0)[:, 2].tolist()
    assert base_seeds == [fail_seed - 1, fail_seed + 1]  # the next seed of the range replaces it


def test_collect_refuses_other_settings_and_bad_arguments(pool, tmp_path):
    with pytest.raises(StoreError, match="image_size: store has 32, asked for 48"):
        collect(tiny_config(pool, image_size=48), progress=False)
    with pytest.raises(StoreError, match="perturb: store has 0.0, asked for 0.01"):
        collect(tiny_config(pool, perturb=0.01), progress=False)  # clean and recovery data never mix
    with pytest.raises(ValueError, match="perturb .* must be >= 0"):
        tiny_config(tmp_path, perturb=-0.01)
    with pytest.raises(ValueError, match="eval"):
        collect(tiny_config(tmp_path, splits=("eval",)), progress=False)
    (tmp_path / "other" / "train.zarr").mkdir(parents=True)
    (tmp_path / "other" / "train.zarr" / "notes.txt").write_text("mine")
    with pytest.raises(StoreError, match="not a biroad store"):
        collect(tiny_config(tmp_path / "other", splits=("train",)), progress=False)
    assert (tmp_path / "other" / "train.zarr" / "notes.txt").read_text() == "mine"  # untouched


def test_a_changed_expert_is_never_mixed_into_a_store(pool, monkeypatch):
    settings = open_dataset(store_path(pool, "train")).settings
    assert settings.experts == (1, 1)
    assert settings.to_json()["experts"] == {"handover": 1, "pick_up_plate": 1}
    old = settings.to_json()
    del old["experts"]  # stores written before the field hold every task's first expert
    assert StoreSettings.from_json(old) == settings
    monkeypatch.setattr(sim.get_task("handover"), "expert_version", 2)
    with pytest.raises(StoreError, match=r"handover expert: store has version 1, asked for version 2 \(the task has"):
        collect(tiny_config(pool), progress=False)
    with pytest.raises(ValueError, match="one version per task"):
        StoreSettings(split="train", tasks=("handover",), cameras=("front",), image_size=32, nhist=3, experts=(1, 2))


@pytest.mark.slow
def test_recovery_demonstrations_displace_free_arms_and_articulated_holds_and_keep_the_expert_labels(tmp_path):
    kw = {"role_config": C.BASE, "seed": 100_000, "cameras": ("front",), "image_size": SIZE}
    clean = sim.run_expert("put_item_in_drawer", **kw)
    res = sim.run_expert("put_item_in_drawer", perturb=0.01, **kw)
    again = sim.run_expert("put_item_in_drawer", perturb=0.01, **kw)
    assert clean.success and res.success
    np.testing.assert_array_equal(clean.executed, clean.keyposes)
    np.testing.assert_array_equal(res.executed, again.executed)  # the noise comes from the seed
    np.testing.assert_array_equal(res.keyposes, again.keyposes)
    shift = res.executed - res.keyposes
    assert np.all(shift[..., 3:] == 0)  # positions only: rotations and grippers are the expert's
    dist = np.abs(shift[..., :3]).max(-1)
    assert 0 < dist.max() <= 0.02 + 1e-12  # clipped at 2 sigma

    def moved_and_gripper(r):
        is_open = r.keyposes[..., C.KEYPOSE_DIM - 1] > 0.5
        was_open = np.concatenate([np.ones((1, 2), dtype=bool), is_open[:-1]])
        return np.abs(r.executed - r.keyposes).max(-1) > 0, is_open, was_open

    moved, is_open, was_open = moved_and_gripper(res)
    assert not (moved & (is_open != was_open)).any()  # never at a grasp or a release
    assert (moved & is_open).any()  # free arms
    assert (moved & ~is_open).any()  # the arm pulling the drawer: a part on a slide takes up the displacement
    # an arm holding a free object is never displaced (where the object ends up is what a task checks)
    moved, is_open, _ = moved_and_gripper(sim.run_expert("handover", role_config=C.BASE, seed=100_000, perturb=0.01))
    assert moved.any() and not (moved & ~is_open).any()
    # a free arm goes where it was sent, so the next observation shows it off the expert's path (an arm on a
    # door or drawer ends where the joint lets it)
    reached = np.stack([o[C.PROPRIO][:, :3] for o in res.observations[1:]])
    far = (dist > 0.008) & (res.keyposes[..., C.KEYPOSE_DIM - 1] > 0.5)
    assert far.any()
    assert np.abs(reached - res.executed[..., :3]).max(-1)[far].max() < 0.004
    with pytest.raises(ValueError, match="perturb"):
        sim.run_expert("handover", role_config=C.BASE, seed=100_000, perturb=-1.0)
    # a collection perturbs the training split only; the store says so
    collect(tiny_config(tmp_path, tasks=("handover",), train_episodes=1, perturb=0.01), progress=False)
    assert open_dataset(store_path(tmp_path, "train")).settings.perturb == 0.01
    assert open_dataset(store_path(tmp_path, "val")).settings.perturb == 0.0


# -- validation ---------------------------------------------------------------------------------


def _copy(pool: Path, tmp: Path) -> Path:
    import shutil

    dst = tmp / "copy.zarr"
    shutil.copytree(store_path(pool, "train"), dst)
    return dst


@pytest.mark.slow
def test_pushers_are_displaced_only_when_asked_by_a_fraction_of_the_noise(tmp_path):
    kw = {"role_config": C.BASE, "seed": 100_000, "perturb": 0.01}
    plain = sim.run_expert("lift_laptop", **kw)
    pushed = sim.run_expert("lift_laptop", push_scale=0.5, **kw)
    assert plain.success and pushed.success
    closed = pushed.keyposes[..., C.KEYPOSE_DIM - 1] < 0.5  # the laptop's pusher is closed and holds nothing
    was_closed = np.concatenate([np.zeros((1, 2), dtype=bool), closed[:-1]])

    def moved(r):
        return np.abs(r.executed - r.keyposes)[..., :3].max(-1)

    assert (moved(plain)[closed] == 0).all()
    steady = closed & was_closed
    assert (moved(pushed)[steady] > 0).any() and moved(pushed)[steady].max() <= 0.5 * 2 * 0.01 + 1e-12
    np.testing.assert_array_equal(moved(pushed)[~closed], moved(plain)[~closed])  # the others: the same noise
    # a gripper already pressing on something stays on the expert's path (the plate's presser holds it tipped)
    pressed = sim.run_expert("pick_up_plate", push_scale=0.5, **kw)
    env = sim.BimanualEnv("pick_up_plate", role_config=C.BASE)
    env.reset(seed=100_000)
    touching = []
    for sent in pressed.executed:  # replaying what the arms were sent gives the same physics
        touching.append([env.sim.cell.touches_anything(arm) for arm in (0, 1)])
        env.step(sent)
    env.close()
    touching = np.array(touching)
    closed = pressed.keyposes[..., C.KEYPOSE_DIM - 1] < 0.5
    steady = closed & np.concatenate([np.zeros((1, 2), dtype=bool), closed[:-1]])
    assert (moved(pressed)[steady & touching] == 0).all() and (steady & touching).any()
    assert (moved(pressed)[steady & ~touching] > 0).any()  # on its way, it is displaced
    with pytest.raises(ValueError, match="push_scale"):
        sim.run_expert("lift_laptop", push_scale=2.0, **kw)
    with pytest.raises(ValueError, match="push_scale"):
        tiny_config(tmp_path, perturb=0.01, push_scale=-0.1)
    with pytest.raises(ValueError, match="give perturb too"):
        tiny_config(tmp_path, push_scale=0.3)
    # the store records it; only a perturbed (training) split is pushed
    collect(
        tiny_config(tmp_path, tasks=("lift_laptop",), train_episodes=1, perturb=0.01, push_scale=0.5), progress=False
    )
    assert open_dataset(store_path(tmp_path, "train")).settings.push_scale == 0.5
    assert open_dataset(store_path(tmp_path, "val")).settings.push_scale == 0.0
    with pytest.raises(StoreError, match="push_scale: store has 0.5, asked for 0.0"):
        collect(tiny_config(tmp_path, tasks=("lift_laptop",), train_episodes=1, perturb=0.01), progress=False)


def test_open_dataset_reports_damage_precisely(pool, tmp_path):
    import zarr

    path = _copy(pool, tmp_path)
    store = open_dataset(path)
    _, _, seed, start, _ = store.episodes()[4]
    arr = zarr.open_array(str(path / "proprio"), mode="r+")
    arr[start + 2, 0, 1, 3] = np.nan
    with pytest.raises(
        StoreError,
        match=rf"'proprio' holds a non-finite value at row {start + 2} \(episode 4, seed {seed}, step 2\)",
    ):
        open_dataset(path)
    open_dataset(path, check_values=False)  # the structure is still fine


def test_truncated_and_missing_pieces_are_reported(pool, tmp_path):
    import shutil

    import zarr

    path = _copy(pool, tmp_path)
    rows = open_dataset(path).num_rows
    zarr.open_array(str(path / "depth"), mode="r+").resize((rows - 3, 3, SIZE, SIZE))
    with pytest.raises(StoreError, match="'depth' holds .* rows but .* are committed"):
        open_dataset(path)
    path2 = tmp_path / "b"
    shutil.copytree(store_path(pool, "train"), path2)
    shutil.rmtree(path2 / "roles")
    with pytest.raises(StoreError, match="'roles' is missing"):
        open_dataset(path2)
    path3 = tmp_path / "c"
    shutil.copytree(store_path(pool, "train"), path3)
    chunks = sorted((path3 / "rgb").rglob("c/*/0/0/0/0"))
    chunks[1].unlink()
    with pytest.raises(StoreError, match="'rgb' lacks .* chunk"):
        open_dataset(path3)
    path4 = tmp_path / "d"
    shutil.copytree(store_path(pool, "train"), path4)
    sorted((path4 / "rgb").rglob("c/*/0/0/0/0"))[0].write_bytes(b"not a chunk")
    with pytest.raises(StoreError, match="'rgb' cannot be read near row 0 .*episode 0"):
        open_dataset(path4)


def test_other_schema_versions_and_damaged_manifests_are_refused(pool, tmp_path):
    import shutil

    path = _copy(pool, tmp_path)
    meta = json.loads((path / "zarr.json").read_text())
    meta["attributes"]["schema_version"] = 7
    (path / "zarr.json").write_text(json.dumps(meta))
    with pytest.raises(StoreError, match="schema version 7"):
        open_dataset(path)
    path2 = tmp_path / "m"
    shutil.copytree(store_path(pool, "train"), path2)
    (path2 / "manifest" / "zarr.json").write_text('{"attributes": {"rows": 3')
    with pytest.raises(StoreError, match="manifest .* damaged"):
        open_dataset(path2)
    with pytest.raises(StoreError, match="no biroad store"):
        open_dataset(tmp_path / "nowhere")


# -- compositions -------------------------------------------------------------------------------


def test_composition_counts_are_exact_and_nested(pool):
    path = store_path(pool, "train")
    store = open_dataset(path)
    for comp in ("3_3", "2_1", "3_0", "1_3"):
        b, r = parse_composition(comp)
        ds = KeyposeDataset(store, composition=comp)
        s = ds.summary()
        for task in TASKS:
            assert s["per_task"][f"{task}/base"]["episodes"] == b
            assert s["per_task"][f"{task}/reversed"]["episodes"] == r
            want = store.episodes(task, 0)[:b, 4].sum() + store.episodes(task, 1)[:r, 4].sum()
            got = sum(s["per_task"][f"{task}/{c}"]["rows"] for c in ("base", "reversed"))
            assert got == want
        assert len(ds) == s["rows"] == len(ds.rows)
    small = set(KeyposeDataset(store, composition="1_1").rows)
    assert (
        small
        <= set(KeyposeDataset(store, composition="2_1").rows)
        <= set(KeyposeDataset(store, composition="3_3").rows)
    )
    with pytest.raises(ValueError, match="needs 4 base episodes of handover"):
        KeyposeDataset(store, composition="4_1")
    for bad in ("95:5", "fifty", "0_0"):
        with pytest.raises(ValueError, match="A_B"):
            parse_composition(bad)


def test_samples_and_dataloader(pool):
    import torch

    ds = KeyposeDataset(store_path(pool, "train"), composition="3_1")
    sample = ds[0]
    shapes = {k: v for k, (v, _) in row_arrays(ds.store.settings).items()}
    for k, shape in shapes.items():
        assert np.shape(sample[k]) == shape, k
    assert sample["depth"].dtype == np.float32
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4, shuffle=True)))
    assert batch["rgb"].shape == (4, 3, 3, SIZE, SIZE) and batch["rgb"].dtype == torch.uint8
    assert batch["action"].shape == (4, 1, 2, 8)


def test_an_action_horizon_serves_the_next_keyposes_of_the_same_episode(pool):
    k = 4
    one = KeyposeDataset(store_path(pool, "train"), composition="3_1")
    ds = KeyposeDataset(store_path(pool, "train"), composition="3_1", action_horizon=k)
    assert len(ds) == len(one) and ds.summary()["action_horizon"] == k
    episode, step = ds._data["episode"], ds._data["step"]
    for i in range(len(ds)):
        a = ds[i]["action"]
        assert a.shape == (k, 2, 8) and a.dtype == np.float32
        same = np.flatnonzero(episode == episode[i])  # this episode's rows, in step order
        assert np.array_equal(step[same], np.arange(len(same)))
        for j in range(k):  # the row's own keypose, then the next ones, the last repeated past the episode's end
            nxt = min(step[i] + j, len(same) - 1)
            np.testing.assert_array_equal(a[j], one[int(same[nxt])]["action"][0])
    # an augmentation acts on the whole horizon: mirrored samples mirror every keypose of it
    aug = KeyposeDataset(store_path(pool, "train"), composition="3_1", augment="mirror", action_horizon=k)
    flipped = 0
    for i in range(len(ds)):
        a, plain = aug[i]["action"], ds[i]["action"]
        if not np.array_equal(a, plain):
            np.testing.assert_allclose(a, mirror_poses(plain), atol=1e-6)
            flipped += 1
    assert 0 < flipped < len(ds)
    with pytest.raises(ValueError, match="action_horizon is a number of keyposes"):
        KeyposeDataset(store_path(pool, "train"), composition="3_1", action_horizon=0)


def test_oversampling_balances_configurations(pool):
    ds = KeyposeDataset(store_path(pool, "train"), composition="3_1", oversample=True)
    cfg = ds._data["role_config"][ds.index]
    task = ds._data["task_id"][ds.index]
    for t in range(len(TASKS)):
        assert (cfg[task == t] == 0).sum() == (cfg[task == t] == 1).sum()
    again = KeyposeDataset(store_path(pool, "train"), composition="3_1", oversample=True)
    np.testing.assert_array_equal(ds.index, again.index)  # seeded
    assert len(ds) > len(KeyposeDataset(store_path(pool, "train"), composition="3_1"))


# -- augmentations ------------------------------------------------------------------------------


def test_augmentations_are_involutions_and_change_the_sample(pool):
    ds = KeyposeDataset(store_path(pool, "train"), composition="3_3")
    for i in (0, 9, 20):
        s = ds[i]
        for fn in (swap_arms, mirror):
            once = fn(s, ds.cameras)
            twice = fn(once, ds.cameras)
            for k in s:
                np.testing.assert_allclose(
                    np.asarray(twice[k], dtype=np.float64),
                    np.asarray(s[k], dtype=np.float64),
                    atol=1e-6,
                    err_msg=f"{fn.__name__} {k}",
                )
            assert not np.array_equal(once["action"], s["action"])
        swapped = swap_arms(s, ds.cameras)
        np.testing.assert_array_equal(swapped["rgb"][0], s["rgb"][0])  # the front camera is untouched
        np.testing.assert_array_equal(swapped["rgb"][1], s["rgb"][2])  # the wrist cameras swap
        np.testing.assert_array_equal(swapped["action"][0, 0], s["action"][0, 1])


def test_dataset_augmentation_is_seeded_per_epoch(pool):
    ds = KeyposeDataset(store_path(pool, "train"), composition="3_3", augment="mirror", seed=1)
    plain = KeyposeDataset(store_path(pool, "train"), composition="3_3")
    flipped = [not np.array_equal(ds[i]["action"], plain[i]["action"]) for i in range(len(ds))]
    assert 0.3 < np.mean(flipped) < 0.7  # about half, with p = 0.5
    first = [ds[i]["action"] for i in range(10)]
    ds.set_epoch(1)
    assert any(not np.array_equal(a, ds[i]["action"]) for i, a in enumerate(first))
    ds.set_epoch(0)
    assert all(np.array_equal(a, ds[i]["action"]) for i, a in enumerate(first))


@pytest.mark.parametrize("task", sim.list_tasks())
def test_mirrored_base_observation_is_the_reversed_observation(task):
    """The exact mirror augmentation: a mirrored base sample is what the simulator shows in the
    reversed configuration for the mirrored scene (all six cameras, poses, proprio)."""
    cams = C.CAMERAS
    obs = {}
    for cfg in C.ROLE_CONFIGS:
        env = sim.make(task, role_config=cfg, cameras=cams, image_size=64, point_cloud=False)
        env.reset(seed=0)
        s = env.sim
        s.scene = s.task.sample(episode_rng(task, C.BASE, 3))
        s.task.place(s.view, s.scene)
        mujoco.mj_forward(s.model, s.cell.data)
        obs[cfg] = env._observe()
        env.close()
    base = {k: obs[C.BASE][k] for k in (C.RGB, C.DEPTH, C.INTRINSICS, C.EXTRINSICS)}
    base["proprio"] = obs[C.BASE][C.PROPRIO][None]
    m, rev = mirror(base, cams), obs[C.REVERSED]
    diff = np.abs(m[C.RGB].astype(int) - rev[C.RGB].astype(int)).max(axis=1)
    assert diff.mean() < 2.0 and (diff > 40).mean() < 0.002  # only tessellation seams differ
    close = np.abs(m[C.DEPTH] - rev[C.DEPTH]) < 5e-3
    assert close.mean() > 0.999  # a few silhouette pixels rasterise differently
    np.testing.assert_allclose(m[C.INTRINSICS], rev[C.INTRINSICS], atol=1e-6)
    np.testing.assert_allclose(m[C.EXTRINSICS], rev[C.EXTRINSICS], atol=1e-5)
    np.testing.assert_allclose(m["proprio"][0], rev[C.PROPRIO], atol=1e-5)


def test_mirrored_base_episodes_match_the_reversed_distribution(pool):
    ds = KeyposeDataset(store_path(pool, "train"), composition="3_3")
    a, cfg = ds._data["action"][:, 0], ds._data["role_config"]
    mirrored = np.stack([mirror({"action": x[None]}, ds.cameras)["action"][0] for x in a[cfg == 0]])
    reversed_ = a[cfg == 1]
    # per arm, the mean position of mirrored base keyposes is that of reversed keyposes
    np.testing.assert_allclose(mirrored[..., :3].mean(axis=0), reversed_[..., :3].mean(axis=0), atol=0.05)


def test_the_mirror_keeps_a_samples_configuration_a_scalar_of_its_kind():
    # a mirrored sample's role_config was a 0-d array where the others' is a scalar: collating them warned
    from biroad.data.augment import mirror

    sample = {"role_config": np.int8(0), "proprio": np.zeros((3, 2, 8), np.float32), "roles": np.array([0, 1])}
    out = mirror(sample, ("front",))
    assert type(out["role_config"]) is np.int8 and out["role_config"] == 1
    batch = mirror({**sample, "role_config": np.array([0, 1], np.int8)}, ("front",))["role_config"]
    assert batch.tolist() == [1, 0] and batch.dtype == np.int8
