"""The evaluator: per-episode records, resume, the results file."""

from __future__ import annotations

import json

import pytest

from biroad.data import eval_episodes
from biroad.eval.report import summary_table
from biroad.eval.results import Results
from biroad.eval.rollout import EvalConfig, evaluate, read_records
from tests.helpers import ScriptedPolicy


@pytest.fixture(scope="module")
def run(tiny_run):
    return tiny_run


def test_evaluation_records_resumes_and_writes_results(run, tmp_path, monkeypatch):
    import biroad.eval.rollout as ro

    out = tmp_path / "eval"
    res = evaluate(EvalConfig(checkpoint=str(run), out=str(out), episodes=2, progress=False))
    records = read_records(out / "episodes.jsonl")
    assert len(records) == 4
    assert {(r["task"], r["role_config"]) for r in records} == {("handover", "base"), ("handover", "reversed")}
    assert [r["seed"] for r in records if r["role_config"] == "base"] == eval_episodes("handover", "base", 2)
    for r in records:
        assert set(r) == {"task", "role_config", "seed", "success", "steps", "failure_reason", "seconds"}
        assert 1 <= r["steps"] <= 25 and (r["success"] or r["failure_reason"])
    assert res.methods() == ["3DFA"] and res.compositions() == ["3_3"]
    assert Results.load(out / "results.json").records[0].episodes is not None
    summary_table(res)  # renders
    from biroad._code import code_commit

    assert ro.evaluation_codes(out) == [code_commit()]  # the code that played the episodes
    from biroad._code import platform_info

    assert ro.evaluation_platforms(out) == [platform_info()]  # and the machine (the driver's)

    # an interruption: the last record was cut off mid-write; only that episode is redone
    lines = (out / "episodes.jsonl").read_text().splitlines()
    (out / "episodes.jsonl").write_text("\n".join(lines[:3]) + "\n" + lines[3][:20])
    calls = []
    real = ro.EpisodeRunner.run
    monkeypatch.setattr(ro.EpisodeRunner, "run", lambda self, *a, **kw: calls.append(a) or real(self, *a, **kw))
    monkeypatch.setattr("biroad._code.code_commit", lambda: "other")  # resumed on other code: both listed
    evaluate(EvalConfig(checkpoint=str(run), out=str(out), episodes=2, progress=False))
    assert len(calls) == 1 and ro.evaluation_codes(out) == [code_commit(), "other"]
    assert ro.evaluation_platforms(out) == [platform_info()]  # the same machine: listed once
    evaluate(EvalConfig(checkpoint=str(run), out=str(out), episodes=2, progress=False))  # nothing to play
    assert len(calls) == 1 and ro.evaluation_codes(out) == [code_commit(), "other"]
    again = read_records(out / "episodes.jsonl")
    assert len(again) == 4 and again[:3] == records[:3]
    # a larger evaluation adds episodes, never redoing finished ones
    calls.clear()
    evaluate(EvalConfig(checkpoint=str(run), out=str(out), episodes=3, progress=False))
    assert len(calls) == 2
    data = json.loads((out / "results.json").read_text())
    assert all(len(r["episodes"]) == 3 for r in data["records"])


def test_videos_of_chosen_episodes(run, tmp_path):
    out = tmp_path / "eval"
    evaluate(EvalConfig(checkpoint=str(run), out=str(out), episodes=1, videos=1, progress=False, tasks=("handover",)))
    videos = sorted((out / "videos").glob("*.mp4"))
    assert len(videos) == 2 and all(v.stat().st_size > 1000 for v in videos)


def test_inference_settings_are_recorded_and_one_folder_holds_one_evaluation(run, tmp_path, monkeypatch):
    import biroad.eval.rollout as ro

    out = tmp_path / "eval"
    flat = {"flow_noise": 0.0}
    res = evaluate(EvalConfig(checkpoint=str(run), out=str(out), episodes=1, inference=flat, progress=False))
    assert res.records[0].meta["inference"] == flat
    setup = json.loads((out / "eval.json").read_text())
    assert setup["inference"] == flat and setup["max_steps"] == 25 and setup["step"] == 2
    before = (out / "episodes.jsonl").read_text()
    # the same settings resume (nothing to redo); other settings, another checkpoint or limit are refused
    calls = []
    real = ro.EpisodeRunner.run
    monkeypatch.setattr(ro.EpisodeRunner, "run", lambda self, *a, **kw: calls.append(a) or real(self, *a, **kw))
    evaluate(EvalConfig(checkpoint=str(run), out=str(out), episodes=1, inference=flat, progress=False))
    assert calls == []
    for cfg in (
        EvalConfig(checkpoint=str(run), out=str(out), episodes=1, progress=False),
        EvalConfig(checkpoint=str(run), out=str(out), episodes=1, inference={"flow_noise": 0.5}, progress=False),
        EvalConfig(checkpoint=str(run), out=str(out), episodes=1, inference=flat, max_steps=5, progress=False),
    ):
        with pytest.raises(ValueError, match="holds the episodes of another evaluation"):
            evaluate(cfg)
    assert calls == [] and (out / "episodes.jsonl").read_text() == before
    from biroad.train.checkpoint import load_config

    assert load_config(run, inference=flat)[1].flow_noise == 0.0 and load_config(run)[1].flow_noise == 1.0
    # a field of the architecture is refused before anything is written
    with pytest.raises(ValueError, match="trained architecture"):
        evaluate(EvalConfig(checkpoint=str(run), out=str(tmp_path / "e2"), inference={"num_heads": 1}, progress=False))
    assert not (tmp_path / "e2").exists()


class _Chunked(ScriptedPolicy):
    """Keeps both arms where they are, three keyposes per chunk; counts its resets and predictions."""

    def __init__(self) -> None:
        super().__init__()
        self.config.action_horizon = 3
        self.resets, self.predictions = 0, 0

    def reset(self) -> None:
        self.resets += 1
        super().reset()

    def predict(self, batch, generator=None):
        self.predictions += 1
        return batch["proprio"][:, -1:].expand(-1, 3, -1, -1).clone()  # (1, 3, 2, 8)


def test_every_rollout_resets_the_policy_and_plays_its_chunks_out():
    from biroad.eval.drift import closed_loop_drift, expert_handoff, first_moves
    from biroad.eval.rollout import EpisodeRunner

    policy = _Chunked()
    runner = EpisodeRunner(policy, max_steps=7)
    seeds = eval_episodes("handover", "base", 2)
    records = [runner.run("handover", "base", s) for s in seeds]
    runner.close()
    assert [r["steps"] for r in records] == [7, 7] and all(r["failure_reason"] == "timeout" for r in records)
    # 7 keyposes a chunk of 3 at a time: 3 predictions an episode, none carried into the next
    assert (policy.resets, policy.predictions) == (2, 6)
    policy.resets = 0
    closed_loop_drift(policy, "handover", "base", episodes=1, max_steps=2)
    expert_handoff(policy, "handover", "base", expert_steps=[0, 1], episodes=1, max_steps=2)
    first_moves(policy, "handover", "base", episodes=1)
    assert policy.resets == 1 + 2 + 1  # every episode of every diagnostic starts afresh


@pytest.fixture
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)  # evaluate joins it rather than start one
    yield ray
    ray.shutdown()


@pytest.mark.slow
def test_ray_actors_give_exactly_the_records_of_the_process_pool_and_resume_alike(run, tmp_path, local_ray):

    def without_time(out):
        recs = read_records(out / "episodes.jsonl")
        return sorted(({k: v for k, v in r.items() if k != "seconds"} for r in recs), key=lambda r: str(r))

    kw = dict(checkpoint=str(run), episodes=2, max_steps=4, workers=2, progress=False)
    evaluate(EvalConfig(out=str(tmp_path / "pool"), **kw))
    evaluate(EvalConfig(out=str(tmp_path / "ray"), backend="ray", **kw))
    assert (
        without_time(tmp_path / "ray") == without_time(tmp_path / "pool") and len(without_time(tmp_path / "ray")) == 4
    )
    # resumable whichever backend ran the episodes: a larger evaluation on Ray adds only the new ones
    evaluate(EvalConfig(out=str(tmp_path / "pool"), **{**kw, "episodes": 3}, backend="ray"))
    recs = read_records(tmp_path / "pool" / "episodes.jsonl")
    assert len(recs) == 6 and len({(r["task"], r["role_config"], r["seed"]) for r in recs}) == 6
    with pytest.raises(ValueError, match="backend must be one of"):
        evaluate(EvalConfig(out=str(tmp_path / "x"), backend="slurm", **kw))
