"""The experiment runner end to end, at debug size."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from biroad import sim
from biroad.bench import EXPERIMENTS, FLOW, FLOW_BIROAD, Experiment, MethodSpec, run_experiment
from biroad.data import StoreError, open_dataset
from biroad.eval.results import Results


def test_named_experiments_exist():
    assert {"quick", "main-flow"} <= set(EXPERIMENTS)
    assert EXPERIMENTS["main-flow"].compositions == ("50_50", "95_5")
    assert EXPERIMENTS["main-flow"].eval_episodes == 50
    assert (EXPERIMENTS["main-flow"].perturb, EXPERIMENTS["main-flow"].push_scale) == (0.015, 1 / 3)
    for name in ("main-pi0", "main", "ablations", "data-baselines", "budget"):  # one pool, one set of held-out episodes
        assert EXPERIMENTS[name].pool == "main-flow", name
    for name in ("main", "ablations", "data-baselines"):  # the plain actor and + BiRoAD: main-flow's runs
        shared = [m for m in EXPERIMENTS[name].methods if m.home == "main-flow"]
        assert shared == [replace(FLOW, home="main-flow"), replace(FLOW_BIROAD, home="main-flow")], name
    # the budget check: main-flow's two methods at 95:5, trained again (in its own folder) for twice the steps
    from biroad.policies import get_policy

    budget = EXPERIMENTS["budget"]
    assert budget.methods == (FLOW, FLOW_BIROAD) and budget.compositions == ("95_5",)
    assert budget.steps == 2 * get_policy("flow_actor").train_defaults["cpu"].steps


TINY = dict(
    name="tiny",
    description="smoke",
    methods=(FLOW, FLOW_BIROAD),
    compositions=("2_1",),
    tasks=("handover",),
    train_episodes=2,
    val_episodes=1,
    eval_episodes=1,
    preset="debug",
    steps=2,
    batch_size=2,
    val_every=2,
    image_size=32,
    perturb=0.01,
    push_scale=0.5,
)


@pytest.mark.slow
def test_tiny_experiment_runs_resumes_and_reports(tmp_path, capsys, monkeypatch):
    exp = Experiment(**TINY)
    res = run_experiment(exp, tmp_path, workers=1, progress=True)
    out = capsys.readouterr().out
    assert "| 3DFA |" in out and "| 3DFA + BiRoAD |" in out and "**2:1**" in out
    assert res.methods() == ["3DFA", "3DFA + BiRoAD"]
    folder = tmp_path / "tiny"
    on_disk = Results.load(folder / "results.json")
    assert len(on_disk) == 4 and all(r.episodes for r in on_disk.records)
    assert (folder / "report" / "summary.md").is_file() and (folder / "report" / "per_task.png").is_file()
    assert "| 3DFA + BiRoAD − 3DFA | 2:1 |" in out  # each "X + ..." paired against X on the same episodes
    assert "| 3DFA + BiRoAD − 3DFA | 2:1 |" in (folder / "report" / "paired.md").read_text()
    timings = json.loads((folder / "timings.json").read_text())
    assert {"collect", "train/3dfa-2_1", "eval/3dfa-biroad-2_1"} <= set(timings)
    train_pool = open_dataset(folder / "data" / "train.zarr").settings
    assert (train_pool.perturb, train_pool.push_scale) == (0.01, 0.5)  # the experiment's recovery settings
    # a second run only renders: nothing is trained or evaluated again; without bars it still prints its tables
    before = sorted(p.name for p in (folder / "runs" / "3dfa-2_1" / "checkpoints").iterdir())
    run_experiment(exp, tmp_path, workers=1, progress=False)
    quiet = capsys.readouterr().out
    assert "== tiny" in quiet and "| 3DFA + BiRoAD |" in quiet and "-- train" not in quiet
    assert sorted(p.name for p in (folder / "runs" / "3dfa-2_1" / "checkpoints").iterdir()) == before
    assert json.loads((folder / "timings.json").read_text())["wall"] >= timings["wall"]
    # a task changed since: the pool is refused with the way out, and nothing under the folder is touched
    results = (folder / "results.json").read_bytes()
    monkeypatch.setattr(sim.get_task("handover"), "expert_version", 2)
    with pytest.raises(StoreError, match=r"handover expert: store has version 1.*another results folder \(--root"):
        run_experiment(exp, tmp_path, workers=1, progress=False)
    assert (folder / "results.json").read_bytes() == results


@pytest.mark.slow
def test_trainings_side_by_side_finish_every_run(tmp_path, capsys):
    exp = Experiment(**TINY)
    with pytest.raises(ValueError, match="jobs must be a positive"):
        run_experiment(exp, tmp_path, workers=1, jobs=0)
    res = run_experiment(exp, tmp_path, workers=1, progress=True, jobs=2)
    out = capsys.readouterr().out
    assert "2 trainings, 2 at a time" in out and out.count("   trained 3DFA") == 2
    # both trained side by side: the last one left is evaluated after them, on every core
    assert "FAILED" not in out and "failed" not in out
    folder = tmp_path / "tiny"
    for key in ("3dfa-2_1", "3dfa-biroad-2_1"):
        assert json.loads((folder / "runs" / key / "last.json").read_text())["step"] == 2
        assert len((folder / "eval" / key / "episodes.jsonl").read_text().splitlines()) == 2  # played once each
    assert res.methods() == ["3DFA", "3DFA + BiRoAD"] and all(r.episodes for r in res.records)
    timings = json.loads((folder / "timings.json").read_text())
    assert {"train/3dfa-2_1", "train/3dfa-biroad-2_1", "wall"} <= set(timings)
    run_experiment(exp, tmp_path, workers=1, progress=True, jobs=2)  # finished: nothing is trained again
    assert "-- train" not in capsys.readouterr().out


@pytest.mark.slow
def test_a_run_trained_while_others_train_is_evaluated_on_the_cores_it_leaves(tmp_path, capsys):
    # three trainings two at a time: the first two, trained while another still trains, are evaluated in the
    # trainings' pool; the last there too if the second's evaluation still plays, else after it; every episode is
    # played once and the tables are whole
    exp = Experiment(**{**TINY, "methods": (FLOW, FLOW_BIROAD, MethodSpec(oversample=True))})
    res = run_experiment(exp, tmp_path, workers=2, progress=True, jobs=2)
    out = capsys.readouterr().out
    assert "3 trainings, 2 at a time" in out and "evaluated on the cores it leaves" in out
    assert out.count("beside the trainings") in (2, 3) and "FAILED" not in out and "failed" not in out
    folder = tmp_path / "tiny"
    for key in ("3dfa-2_1", "3dfa-biroad-2_1", "3dfa-minority-oversampling-2_1"):
        assert len((folder / "eval" / key / "episodes.jsonl").read_text().splitlines()) == 2, key
    assert len(res.methods()) == 3 and all(len(r.episodes) == 1 for r in res.records)
    timings = json.loads((folder / "timings.json").read_text())
    assert all(f"eval/{k}" in timings for k in ("3dfa-2_1", "3dfa-biroad-2_1", "3dfa-minority-oversampling-2_1"))


@pytest.mark.slow
def test_training_seeds_add_runs_and_keep_those_already_trained(tmp_path, capsys):
    exp = Experiment(**{**TINY, "methods": (FLOW,)})
    with pytest.raises(ValueError, match=r"seeds must be distinct whole numbers >= 0.*got \[1, 1\]"):
        run_experiment(exp, tmp_path, workers=1, seeds=[1, 1])
    run_experiment(exp, tmp_path, workers=1, progress=False)  # the experiment's own seed, 0
    assert "-- train 3DFA at 2_1 (" in capsys.readouterr().out  # no bars, but the status lines
    folder = tmp_path / "tiny"
    seed0 = folder / "runs" / "3dfa-2_1"
    weights = {p.relative_to(seed0): p.read_bytes() for p in (seed0 / "checkpoints").rglob("*.safetensors")}
    res = run_experiment(exp, tmp_path, workers=1, progress=True, seeds=(0, 1))
    out = capsys.readouterr().out
    # only the new seed is trained and it gets a folder of its own; seed 0's run is the one already there
    assert out.count("-- train") == 1 and "-- train 3DFA at 2_1, seed 1" in out
    assert (
        weights
        and {p.relative_to(seed0): p.read_bytes() for p in (seed0 / "checkpoints").rglob("*.safetensors")} == weights
    )
    assert json.loads((folder / "runs" / "3dfa-2_1-seed1" / "config.json").read_text())["train"]["seed"] == 1
    assert sorted(r.train_seed for r in res.records) == [0, 0, 1, 1]
    assert sorted(r.train_seed for r in Results.load(folder / "results.json").records) == [0, 0, 1, 1]
    # one task: Mean is the mean over both seeds and both configurations
    assert res.metrics("3DFA", "2_1").mean == pytest.approx(sum(r.rate for r in res.records) / 4)


def test_every_named_experiment_has_distinct_method_names():
    from biroad.policies import make_policy
    from biroad.train import TrainConfig, method_label

    for exp in EXPERIMENTS.values():
        labels = [
            method_label(
                m.policy,
                make_policy(m.policy, "debug", **m.overrides).config,
                TrainConfig(
                    data="x",
                    out="y",
                    augment=m.augment,
                    oversample=m.oversample,
                    mirror_consistency=m.mirror_consistency,
                ),
            )
            for m in exp.methods
        ]
        assert len(set(labels)) == len(labels), (exp.name, labels)
    assert "3DFA + Param.-matched MLP (full)" in [
        method_label(
            "flow_actor", make_policy("flow_actor", "debug", **m.overrides).config, TrainConfig(data="x", out="y")
        )
        for m in EXPERIMENTS["ablations"].methods
    ]


@pytest.mark.slow
def test_an_experiment_with_a_shared_pool_trains_other_policies_on_the_same_episodes(tmp_path, capsys, monkeypatch):
    from biroad.bench import PI0, PI0_BIROAD

    flow = Experiment(**TINY)
    monkeypatch.setitem(EXPERIMENTS, "tiny", flow)
    run_experiment(flow, tmp_path, workers=1, progress=False)
    store = tmp_path / "tiny" / "data" / "train.zarr"
    before = {p: p.stat().st_mtime_ns for p in store.rglob("*") if p.is_file()}
    vla = Experiment(**{**TINY, "name": "tiny-pi0", "methods": (PI0, PI0_BIROAD), "pool": "tiny", "train_episodes": 9})
    res = run_experiment(vla, tmp_path, workers=1, progress=True)
    out = capsys.readouterr().out
    assert not (tmp_path / "tiny-pi0" / "data").exists()  # no pool of its own: the owner's, as it was
    assert {p: p.stat().st_mtime_ns for p in store.rglob("*") if p.is_file()} == before
    assert res.methods() == ["π0-arch. (from scratch)", "π0-arch. (from scratch) + BiRoAD"]
    assert "| π0-arch. (from scratch) + BiRoAD |" in out
    for key in ("pi0-arch-from-scratch-2_1", "pi0-arch-from-scratch-biroad-2_1"):
        config = json.loads((tmp_path / "tiny-pi0" / "runs" / key / "config.json").read_text())
        assert config["train"]["data"] == str(store) and config["policy"] == "pi0"
    # the same held-out episodes as the owner's evaluations
    seeds = lambda r: [e["seed"] for e in r.episodes]  # noqa: E731
    owner = Results.load(tmp_path / "tiny" / "results.json")
    assert {seeds(r) == seeds(owner.records[0]) for r in res.records if r.role_config == "base"} == {True}


def test_a_part_of_fewer_families_reuses_the_pool_for_methods_trained_per_family(tmp_path):
    from biroad.bench import PERACT2, _pool_tasks
    from biroad.data import DemoStore, store_path
    from biroad.data.store import StoreSettings

    three = ("handover", "lift_laptop", "pick_up_plate")
    data = tmp_path / "pool" / "data"
    per_task = Experiment(**{**TINY, "methods": (PERACT2,), "tasks": three})
    assert _pool_tasks(data, ("handover",), per_task) == ("handover",)  # no pool yet: collect these
    settings = StoreSettings(split="train", tasks=three, cameras=("front",), image_size=32, nhist=1)
    DemoStore.create_or_open(store_path(data, "train"), settings, {})
    assert _pool_tasks(data, ("lift_laptop", "handover"), per_task) == three  # the pool as it is
    assert _pool_tasks(data, three, per_task) == three
    assert _pool_tasks(data, ("handover", "sweep_to_dustpan"), per_task) == ("handover", "sweep_to_dustpan")
    mixed = Experiment(**{**TINY, "methods": (PERACT2, FLOW), "tasks": three})
    with pytest.raises(ValueError, match=r"3DFA train one model on all of them.*--methods peract2"):
        _pool_tasks(data, ("handover",), mixed)


@pytest.mark.slow
def test_main_shares_the_runs_of_their_home_and_trains_per_task_methods_per_family(tmp_path, monkeypatch):
    from dataclasses import replace

    from biroad.bench import PERACT2

    two = ("handover", "pick_up_plate")
    flow = Experiment(**{**TINY, "methods": (FLOW,), "tasks": two})
    monkeypatch.setitem(EXPERIMENTS, "tiny", flow)
    run_experiment(flow, tmp_path, workers=1, progress=False)
    flow_ckpts = tmp_path / "tiny" / "runs" / "3dfa-2_1" / "checkpoints"
    before = {p: p.stat().st_mtime_ns for p in flow_ckpts.rglob("*") if p.is_file()}
    # the trainer's speed options change float rounding only: a run made without them is reused, not refused
    run_experiment(flow, tmp_path, workers=1, progress=False, channels_last=True)
    assert {p: p.stat().st_mtime_ns for p in flow_ckpts.rglob("*") if p.is_file()} == before
    main = Experiment(**{**TINY, "name": "tiny-main", "methods": (PERACT2, replace(FLOW, home="tiny")), "pool": "tiny",
                         "tasks": two})  # fmt: skip
    res = run_experiment(main, tmp_path, workers=1, progress=False)
    assert res.methods() == ["PerAct2", "3DFA"]
    assert sorted(p.name for p in (tmp_path / "tiny-main" / "runs").iterdir()) == [
        "peract2-2_1-handover",
        "peract2-2_1-pick_up_plate",
    ]  # 3DFA's run is its home's, not trained again
    assert {p: p.stat().st_mtime_ns for p in flow_ckpts.rglob("*") if p.is_file()} == before
    for task in two:
        config = json.loads((tmp_path / "tiny-main" / "runs" / f"peract2-2_1-{task}" / "config.json").read_text())
        assert config["train"]["tasks"] == [task]
        (rec,) = [r for r in res.records if (r.method, r.task, r.role_config) == ("PerAct2", task, "base")]
        assert f"peract2-2_1-{task}" in rec.meta["checkpoint"]
    assert {"3dfa-2_1" in r.meta["checkpoint"] for r in res.records if r.method == "3DFA"} == {True}
    # a part of fewer families, per family: the pool and the family's run as they are, its own tables
    peract2_ckpts = tmp_path / "tiny-main" / "runs" / "peract2-2_1-handover" / "checkpoints"
    kept = {p: p.stat().st_mtime_ns for p in peract2_ckpts.rglob("*") if p.is_file()}
    pool_before = (tmp_path / "tiny" / "data" / "train.zarr" / "zarr.json").stat().st_mtime_ns
    part = run_experiment(main, tmp_path, workers=1, progress=False, tasks=("handover",), methods=["peract2"])
    assert {(r.method, r.task) for r in part.records} == {("PerAct2", "handover")}
    assert {p: p.stat().st_mtime_ns for p in peract2_ckpts.rglob("*") if p.is_file()} == kept
    assert (tmp_path / "tiny" / "data" / "train.zarr" / "zarr.json").stat().st_mtime_ns == pool_before
    assert Results.load(tmp_path / "tiny-main" / "parts" / "peract2-2_1-handover" / "results.json").tasks() == [
        "handover"
    ]  # a part of fewer families keeps its tables apart from the part of all of them
    assert not (tmp_path / "tiny-main" / "parts" / "peract2-2_1").exists()
    # a home run trained with other settings is refused, not resumed
    other = Experiment(**{**TINY, "name": "tiny-other", "methods": (replace(FLOW, home="tiny"),), "pool": "tiny",
                          "tasks": two, "val_every": 1})  # fmt: skip
    with pytest.raises(ValueError, match=r"trained with other settings \(ckpt_every=2, val_every=2\)"):
        run_experiment(other, tmp_path, workers=1, progress=False)


@pytest.mark.slow
def test_a_run_stopped_before_its_first_checkpoint_is_set_aside_and_trained_afresh(tmp_path, capsys):
    exp = Experiment(**{**TINY, "methods": (FLOW,)})
    run = tmp_path / "tiny" / "runs" / "3dfa-2_1"
    run.mkdir(parents=True)
    (run / "config.json").write_text("{}")  # what a training killed before step 1's checkpoint leaves
    (run / "metrics.jsonl").write_text('{"step": 1}\n')
    run_experiment(exp, tmp_path, workers=1, progress=True)
    assert json.loads((run / "last.json").read_text())["step"] == 2
    (stale,) = (tmp_path / "tiny" / "stale").iterdir()
    assert stale.name.startswith("3dfa-2_1-") and (stale / "metrics.jsonl").read_text() == '{"step": 1}\n'
    assert "holds no checkpoint" in capsys.readouterr().out


def test_a_part_names_methods_and_compositions_the_experiment_has():
    from biroad.bench import method_slugs, select_part

    main = EXPERIMENTS["main"]
    assert method_slugs(main) == [
        "dp3",
        "act",
        "peract2",
        "pi0-arch-from-scratch",
        "pi0-arch-from-scratch-biroad",
        "3dfa",
        "3dfa-biroad",
    ]
    assert select_part(main) is None
    part = select_part(main, ["act", "dp3", "act"], ["50_50"])
    assert part.name == "main:dp3+act-50_50"  # the experiment's order, once each
    assert [m.policy for m in part.methods] == ["dp3", "act"] and part.compositions == ("50_50",)
    assert select_part(main, compositions=["95_5"]).methods == main.methods
    with pytest.raises(ValueError, match=r"main has no method 'dp4'; its methods: dp3, act, peract2"):
        select_part(main, ["dp4"])
    with pytest.raises(ValueError, match=r"main has no composition '19_1'; its compositions: 50_50, 95_5"):
        select_part(main, compositions=["19_1"])


def test_timings_of_calls_side_by_side_add_up(tmp_path):
    from biroad.bench import _Timings

    path = tmp_path / "timings.json"
    one, two = _Timings(path), _Timings(path)  # two parts of an experiment running at once
    one.add("train/a", 10.0)
    two.add("train/b", 20.0)
    one.add("train/a", 1.0)
    data = json.loads(path.read_text())
    assert (data["train/a"], data["train/b"]) == (11.0, 20.0)
    assert 0 <= data["wall"] < 60  # each call's own time once, not again with every write


@pytest.mark.slow
def test_a_part_trains_the_runs_of_the_whole_and_keeps_its_tables_apart(tmp_path, capsys):
    exp = Experiment(**TINY)
    res = run_experiment(exp, tmp_path, workers=1, progress=True, methods=["3dfa-biroad"])
    assert capsys.readouterr().out.count("-- train") == 1 and res.methods() == ["3DFA + BiRoAD"]
    folder = tmp_path / "tiny"
    part = Results.load(folder / "parts" / "3dfa-biroad-2_1" / "results.json")
    assert part.methods() == ["3DFA + BiRoAD"] and (folder / "parts" / "3dfa-biroad-2_1" / "report").is_dir()
    assert not (folder / "results.json").exists()  # the whole's tables are not written by a part
    # the same part on other seeds keeps its own tables beside it, not over it
    run_experiment(exp, tmp_path, workers=1, progress=False, methods=["3dfa-biroad"], seeds=(1,))
    assert Results.load(folder / "parts" / "3dfa-biroad-2_1-seed1" / "results.json").records[0].train_seed == 1
    assert {r.train_seed for r in Results.load(folder / "parts" / "3dfa-biroad-2_1" / "results.json").records} == {0}
    capsys.readouterr()
    ckpts = folder / "runs" / "3dfa-biroad-2_1" / "checkpoints"
    before = {p: p.stat().st_mtime_ns for p in ckpts.rglob("*") if p.is_file()}
    whole = run_experiment(exp, tmp_path, workers=1, progress=True)
    out = capsys.readouterr().out
    assert out.count("-- train") == 1 and "-- train 3DFA at 2_1" in out  # the part's run is not trained again
    assert {p: p.stat().st_mtime_ns for p in ckpts.rglob("*") if p.is_file()} == before
    assert whole.methods() == ["3DFA", "3DFA + BiRoAD"]
    assert Results.load(folder / "results.json").methods() == ["3DFA", "3DFA + BiRoAD"]
    assert {"train/3dfa-2_1", "train/3dfa-biroad-2_1"} <= set(json.loads((folder / "timings.json").read_text()))


@pytest.mark.slow
def test_committed_results_stand_for_runs_another_machine_trained(tmp_path, capsys):
    """``--reuse``: a part's results file, made under one root (a machine gone since), stands for its runs under
    another root with the same pool; another pool, other settings or other held-out episodes are refused."""
    import shutil

    exp = Experiment(**TINY)
    there, here = tmp_path / "there", tmp_path / "here"
    run_experiment(exp, there, workers=1, progress=False, methods=["3dfa-biroad"])
    part = there / "tiny" / "parts" / "3dfa-biroad-2_1" / "results.json"
    made = Results.load(part)
    prov = made.records[0].meta["bench"]
    assert prov["run"] == "3dfa-biroad-2_1" and prov["train"]["steps"] == 2 and prov["train_seconds"] > 0
    run_seconds = json.loads((there / "tiny" / "runs" / "3dfa-biroad-2_1" / "last.json").read_text())["seconds"]
    assert prov["train_seconds"] == round(run_seconds, 1)  # the run's own time, kept with its checkpoints
    assert set(prov["pool"]) == {"train", "val"} and prov["policy_config"]["biroad"] == "biroad"
    from biroad._code import code_commit

    assert prov["trained_commit"] == prov["commit"] == code_commit()  # trained and evaluated by this code
    from biroad._code import platform_info

    assert prov["platform"] == {"pool": [platform_info(with_torch=False)], "evaluation": [platform_info()]}
    committed = tmp_path / "committed.json"
    shutil.copy(part, committed)
    shutil.copytree(there / "tiny" / "data", here / "tiny" / "data")  # the same pool, as collected again
    shutil.rmtree(there)
    capsys.readouterr()  # the first root's lines
    whole = run_experiment(exp, here, workers=1, progress=True, reuse=[committed])
    out = capsys.readouterr().out
    assert "3DFA + BiRoAD at 2_1: reused (run 3dfa-biroad-2_1, trained" in out
    assert out.count("-- train") == 1 and "-- train 3DFA at 2_1" in out
    assert not (here / "tiny" / "runs" / "3dfa-biroad-2_1").exists()
    assert whole.methods() == ["3DFA", "3DFA + BiRoAD"]
    for rec in made.records:  # the same episodes, the same outcomes, the provenance as it was made
        again = next(r for r in whole.records if r.key == rec.key)
        assert again.episodes == rec.episodes and again.meta["bench"] == prov
    # other held-out episodes, other settings, another pool, a file without provenance: refused, with the way out
    with pytest.raises(ValueError, match=r"evaluated on 1 episodes of handover/base.*give --episodes 1"):
        run_experiment(exp, here, workers=1, progress=False, reuse=[committed], eval_episodes=2)
    part_only = {"workers": 1, "progress": False, "methods": ["3dfa-biroad"]}
    # evaluated on more of the same held-out range: its first episodes stand for a run evaluated on fewer
    from biroad.data import eval_episodes

    more = json.loads(committed.read_text())
    for rec in more["records"]:
        rec["episodes"].append({"seed": eval_episodes(rec["task"], rec["role_config"], 2)[1], "success": True})
        rec.pop("success_rate", None)
    (tmp_path / "more.json").write_text(json.dumps(more))
    capsys.readouterr()
    trimmed = run_experiment(exp, here, reuse=[tmp_path / "more.json"], **{**part_only, "progress": True})
    assert "; the first 1 of its 2 episodes a configuration)" in capsys.readouterr().out
    for rec in made.records:
        again = next(r for r in trimmed.records if r.key == rec.key)
        assert again.episodes == rec.episodes and again.rate == rec.rate
        assert again.meta["bench"] == {**prov, "episodes_of": 2}
    # the same run's records in two files (two studies' files share it) are taken once; different ones are refused
    shutil.copy(committed, tmp_path / "copy.json")
    twice = run_experiment(exp, here, reuse=[committed, tmp_path / "copy.json"], **part_only)
    assert sorted(r.key for r in twice.records) == sorted(r.key for r in made.records)
    with pytest.raises(ValueError, match=r"is in \S*committed.json and \S*more.json, with different records; give one"):
        run_experiment(exp, here, reuse=[committed, tmp_path / "more.json"], **part_only)
    with pytest.raises(ValueError, match=r"other training settings \(schedule_steps: 2 there, 3 here; steps: 2 there"):
        run_experiment(replace(exp, steps=3), here, reuse=[committed], **part_only)
    # a file written before a config field existed stands for the field's default (the old behaviour), no other
    from biroad.policies.flow_actor import FlowActorConfig

    older = json.loads(committed.read_text())
    for rec in older["records"]:
        del rec["meta"]["bench"]["policy_config"]["proprio_context"]
    (tmp_path / "older.json").write_text(json.dumps(older))
    again = run_experiment(exp, here, reuse=[tmp_path / "older.json"], **part_only)
    assert {r.key for r in again.records} == {r.key for r in made.records}
    width = prov["policy_config"]["embedding_dim"]
    assert width != FlowActorConfig.embedding_dim  # the debug preset's, not the class default
    for rec in older["records"]:
        del rec["meta"]["bench"]["policy_config"]["embedding_dim"]
    (tmp_path / "older2.json").write_text(json.dumps(older))
    with pytest.raises(ValueError, match=rf"another policy config \(embedding_dim: None there, {width} here"):
        run_experiment(exp, here, reuse=[tmp_path / "older2.json"], **part_only)
    raw = json.loads(committed.read_text())
    for rec in raw["records"]:
        rec["meta"]["bench"]["pool"]["train"] = "0" * 64
    (tmp_path / "other_pool.json").write_text(json.dumps(raw))
    with pytest.raises(ValueError, match=r"another pool \(train: '0000[^)]*\); it cannot"):  # same platform
        run_experiment(exp, here, reuse=[tmp_path / "other_pool.json"], **part_only)
    other = "SSE3" if platform_info()["simd"] != "SSE3" else "AVX2"  # a SIMD level not this machine's
    for rec in raw["records"]:  # the pool collected on another platform: the error says where each was made
        rec["meta"]["bench"]["platform"]["pool"] = [{**platform_info(), "simd": other}]
    (tmp_path / "other_platform.json").write_text(json.dumps(raw))
    with pytest.raises(ValueError, match=rf"\(collected on {other}, this one is {platform_info()['simd']}: a pool"):
        run_experiment(exp, here, reuse=[tmp_path / "other_platform.json"], **part_only)
    fresh = tmp_path / "fresh"  # no pool yet: refused before the collection, which would end in the refusal above
    with pytest.raises(ValueError, match=rf"another platform \(\S*other_platform.json: {other}\); this machine is"):
        run_experiment(exp, fresh, reuse=[tmp_path / "other_platform.json"], **part_only)
    assert not (fresh / "tiny" / "data").exists()
    for rec in raw["records"]:
        del rec["meta"]["bench"]
    (tmp_path / "legacy.json").write_text(json.dumps(raw))
    with pytest.raises(ValueError, match=r"carry no bench provenance"):
        run_experiment(exp, here, reuse=[tmp_path / "legacy.json"], **part_only)


def test_a_runs_provenance_names_each_change_of_code_once(tmp_path):
    from biroad.bench import _bench_meta

    run, ev = tmp_path / "run", tmp_path / "eval"
    run.mkdir()
    ev.mkdir()
    legs = [{"step": 10, "commit": "a"}, {"step": 20, "commit": "b"}, {"step": 30, "commit": "b"}]
    (run / "config.json").write_text(json.dumps({"code": {"commit": "a", "resumed": legs}}))
    (ev / "eval.json").write_text(json.dumps({"codes": ["b", "c"], "platforms": [{"simd": "AVX2"}]}))
    made = _bench_meta("main-flow", run, ev, {}, {}, [{"simd": "AVX512_SKX"}])
    assert made["trained_commit"] == "a, resumed at step 20 on b" and made["commit"] == "b + c"
    assert made["platform"] == {"pool": [{"simd": "AVX512_SKX"}], "evaluation": [{"simd": "AVX2"}]}
    (ev / "eval.json").write_text("{}")  # a folder older than the record: not guessed
    older = _bench_meta("main-flow", run, ev, {}, {})
    assert older["commit"] is None and older["platform"] == {"pool": None, "evaluation": None}
