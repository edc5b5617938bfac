"""Rolling a trained policy out on the held-out evaluation episodes.

``evaluate(EvalConfig(checkpoint=..., out=...))`` runs every (task, configuration, seed) of the fixed
evaluation seeds (``biroad.data.eval_episodes``; 50 + 50 per family by default), one simulator per
worker process, at most 25 keyposes per episode. Each finished episode is appended at once to
``<out>/episodes.jsonl`` (task, configuration, seed, success, steps, failure reason, seconds), so an
interrupted evaluation resumes without redoing finished episodes. ``<out>/results.json`` (the schema
of ``biroad.eval.results``) is rebuilt from those records after every run; ``biroad report`` renders it.

``inference={"flow_noise": 0.0}`` evaluates with inference settings other than the checkpoint's (fields
the policy registers as inference-time only). ``<out>/eval.json`` records the checkpoint, its step, the
inference settings and the keypose limit, and a resume with other ones is refused: the records of one
folder always come from one policy.

``EpisodeRunner(policy).run(task, role_config, seed)`` plays one episode of any ``Policy`` (``reset()`` at
its start, then ``select_action`` per keypose) and returns its record; ``evaluate`` runs one per worker
process, or one per Ray actor (``backend="ray"``: on a cluster, one simulator per CPU), the records the same.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from biroad._io import atomic_write_text
from biroad._progress import progress_bar
from biroad.constants import DEFAULT_MAX_STEPS
from biroad.eval.results import Results
from biroad.roles import ROLE_CONFIGS

EPISODES_FILE = "episodes.jsonl"
RESULTS_FILE = "results.json"
SETUP_FILE = "eval.json"


@dataclass(frozen=True)
class EvalConfig:
    checkpoint: str  # a checkpoint folder, a run folder (its best checkpoint) or best.json / last.json
    out: str  # folder for episodes.jsonl, results.json and videos/
    tasks: tuple[str, ...] | None = None  # default: the tasks the policy was trained on
    episodes: int = 50  # per task and configuration
    workers: int = 1  # simulators at a time: processes on this machine, or Ray actors (``backend="ray"``)
    backend: str = "process"  # "process": a pool of processes here; "ray": Ray actors, on a cluster or locally
    ray_address: str | None = (
        None  # backend "ray": the cluster ("auto", "ray://host:10001"); None: RAY_ADDRESS or local
    )
    max_steps: int = DEFAULT_MAX_STEPS
    method: str | None = None  # the name in results (default: the training run's)
    composition: str | None = None  # default: the training run's
    train_seed: int | None = None  # default: the training run's seed
    videos: int = 0  # film the first N episodes of every task and configuration (front camera)
    inference: dict[str, Any] = field(default_factory=dict)  # inference-time config fields, e.g. flow_steps
    video_camera: str = "front"
    progress: bool = True
    extra: dict[str, Any] = field(default_factory=dict)  # kept in the results' meta


# -- one episode ------------------------------------------------------------------------------------


def policy_batch(obs: dict[str, np.ndarray], history: list[np.ndarray], instruction: str, nhist: int) -> dict:
    """A batch of one for ``policy.predict``: an environment observation, the proprio history so far
    (oldest first; the last ``nhist`` are used) and the instruction."""
    import torch

    from biroad import constants as C

    batch: dict[str, Any] = {
        k: torch.from_numpy(np.ascontiguousarray(obs[k]))[None] for k in (C.RGB, C.DEPTH, C.INTRINSICS, C.EXTRINSICS)
    }
    batch["proprio"] = torch.from_numpy(np.stack(history[-nhist:]))[None]
    batch["instruction"] = [instruction]
    return batch


def _generator(seed: int, step: int) -> Any:
    import torch

    return torch.Generator().manual_seed(seed * 1000 + step)


def predict_keypose(
    policy: Any, obs: dict[str, np.ndarray], history: list[np.ndarray], instruction: str, seed: int, step: int
) -> np.ndarray:
    """The keypose ``(2, 8)`` the evaluation sends at ``step`` of episode ``seed`` (``policy.select_action``: the
    next of the policy's current chunk). A chunk's noise comes from the episode's seed and the step it is predicted
    at, so every diagnostic that rolls an evaluation episode out sees the same; call ``policy.reset()`` first."""
    batch = policy_batch(obs, history, instruction, policy.nhist)
    return policy.select_action(batch, generator=_generator(seed, step))[0].double().numpy()


def predict_chunk(
    policy: Any, obs: dict[str, np.ndarray], history: list[np.ndarray], instruction: str, seed: int, step: int
) -> np.ndarray:
    """The keyposes ``(K, 2, 8)`` the policy predicts from this observation afresh (``policy.predict``, the noise
    of ``predict_keypose`` at this step), whatever chunk it is executing."""
    batch = policy_batch(obs, history, instruction, policy.nhist)
    return policy.predict(batch, generator=_generator(seed, step))[0].double().numpy()


class EpisodeRunner:
    """Rolls a policy out on evaluation episodes: ``run(task, role_config, seed)`` plays one episode of at most
    ``max_steps`` keyposes and returns its record. One simulator per task and configuration, made on first use
    and kept; ``close()`` frees them."""

    def __init__(self, policy: Any, *, max_steps: int = DEFAULT_MAX_STEPS, video_camera: str = "front") -> None:
        self.policy, self.max_steps, self.video_camera = policy, max_steps, video_camera
        self._envs: dict[tuple[str, str], Any] = {}

    def env(self, task: str, role_config: str) -> Any:
        from biroad.sim import make

        key = (task, role_config)
        if key not in self._envs:
            spec = self.policy.data_spec
            self._envs[key] = make(
                task,
                role_config=role_config,
                cameras=spec.cameras,
                image_size=spec.image_size,
                max_steps=self.max_steps,
                point_cloud=spec.point_cloud,
            )
        return self._envs[key]

    def run(
        self,
        task: str,
        role_config: str,
        seed: int,
        *,
        video: str | None = None,
        on_step: Callable[[int, np.ndarray, dict[str, np.ndarray], dict[str, Any]], None] | None = None,
    ) -> dict[str, Any]:
        """Play episode ``(task, role_config, seed)``; film it to ``video`` (.mp4) if given. ``on_step(step, action,
        obs, info)`` is called after each keypose is executed (a diagnostic's look at the episode; it changes
        nothing in it)."""
        from biroad import constants as C

        policy, env = self.policy, self.env(task, role_config)
        start = time.perf_counter()
        film = _Film(env, self.video_camera) if video else None
        try:
            obs, info = env.reset(seed=seed)
            policy.reset()
            if film is not None:  # the first frame, also when the first keypose is refused
                film.grab()
            history = [obs[C.PROPRIO]] * policy.nhist
            success, failure, steps = False, None, 0
            for step in range(self.max_steps):
                action = predict_keypose(policy, obs, history, env.instruction, seed, step)
                obs, _, terminated, truncated, info = env.step(action)
                if on_step is not None:
                    on_step(step, action, obs, info)
                history.append(obs[C.PROPRIO])
                steps = step + 1
                success, failure = info["success"], info["failure_reason"]
                if terminated or truncated:
                    break
        finally:
            if film is not None:
                film.close()
        if film is not None:
            film.write(video)
        return {
            "task": task,
            "role_config": role_config,
            "seed": seed,
            "success": bool(success),
            "steps": steps,
            "failure_reason": None if success else failure,
            "seconds": round(time.perf_counter() - start, 3),
        }

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()


class _Film:
    """Frames of an episode from one camera at 25 fps of simulated time, 256 x 256."""

    def __init__(self, env: Any, camera: str) -> None:
        from biroad.sim.render import Renderer

        self.env, self.frames = env, []
        self.renderer = Renderer(env.sim.model, 256, 256)
        self.cam_id = env.sim.cell.camera_ids[camera]
        self.calls = 0
        env.sim.executor.frame_callback = self._tick

    def grab(self) -> None:
        self.frames.append(self.renderer.render(self.env.sim.cell.data, self.cam_id)[0].transpose(1, 2, 0))

    def _tick(self) -> None:  # called every 20 ms of simulated time: keep every other frame
        self.calls += 1
        if self.calls % 2 == 0:
            self.grab()

    def close(self) -> None:
        self.env.sim.executor.frame_callback = None
        self.renderer.close()

    def write(self, path: str) -> None:
        if not self.frames:
            return
        import imageio.v2 as imageio

        Path(path).parent.mkdir(parents=True, exist_ok=True)
        imageio.mimwrite(path, self.frames + [self.frames[-1]] * 10, fps=25, macro_block_size=1)


# -- worker processes: a thin wrapper around one runner each ----------------------------------------------

_runner: EpisodeRunner | None = None  # the worker process's runner


def _load_runner(checkpoint: str, inference: dict[str, Any], max_steps: int, camera: str) -> EpisodeRunner:
    """The policy of ``checkpoint`` on one thread (as every worker), in a runner."""
    import torch

    from biroad.policies.checkpoint import load_policy

    os.environ["OMP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)
    return EpisodeRunner(load_policy(checkpoint, inference=inference).eval(), max_steps=max_steps, video_camera=camera)


BACKENDS = ("process", "ray")


def _run_on_ray(jobs: list[tuple], runner_args: tuple, cfg: EvalConfig):
    """The episodes as calls to ``cfg.workers`` Ray actors, one simulator and one policy each (one CPU), in the
    order they finish. Joins the cluster at ``cfg.ray_address`` (or ``RAY_ADDRESS``), else starts Ray here with
    ``cfg.workers`` CPUs; the checkpoint's path must be readable where the actors run (shared storage)."""
    try:
        import ray
        from ray.util import ActorPool
    except ImportError:
        raise RuntimeError("backend 'ray' needs Ray: pip install 'biroad[ray]'") from None
    started = not ray.is_initialized()
    if started:
        if cfg.ray_address or os.environ.get("RAY_ADDRESS"):
            ray.init(address=cfg.ray_address, log_to_driver=False)
        else:
            ray.init(num_cpus=cfg.workers, include_dashboard=False, log_to_driver=False)
    try:
        worker = ray.remote(num_cpus=1, runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}})(_RayEpisodes)
        pool = ActorPool([worker.remote(*runner_args) for _ in range(max(1, min(cfg.workers, len(jobs))))])
        yield from pool.map_unordered(lambda actor, job: actor.run.remote(*job), jobs)
    finally:
        if started:
            ray.shutdown()


class _RayEpisodes:
    """A Ray actor holding one ``EpisodeRunner`` (the process pool's worker, as an actor)."""

    def __init__(self, *runner_args: Any) -> None:
        self.runner = _load_runner(*runner_args)

    def run(self, task: str, role_config: str, seed: int, video: str | None) -> dict[str, Any]:
        return self.runner.run(task, role_config, seed, video=video)


def _init_worker(*args: Any) -> None:
    global _runner
    _runner = _load_runner(*args)


def _run_in_worker(task: str, role_config: str, seed: int, video: str | None) -> dict[str, Any]:
    assert _runner is not None, "the worker was not initialised"
    return _runner.run(task, role_config, seed, video=video)


# -- main side ------------------------------------------------------------------------------------------


def read_records(path: Path) -> list[dict[str, Any]]:
    """The finished episodes of ``episodes.jsonl`` (a torn last line, from an interruption, is skipped)."""
    if not path.is_file():
        return []
    records = []
    lines = path.read_text().splitlines()
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                continue  # cut off mid-write: that episode is not finished
            raise ValueError(f"{path}: line {i + 1} is not a JSON record; fix or move the file") from None
    return records


def _drop_torn_tail(path: Path) -> None:
    """Cut a last line that an interruption left half-written (it is no finished episode)."""
    if not path.is_file():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with open(path, "r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)


def _append(path: Path, record: dict[str, Any]) -> None:
    with open(path, "ab") as f:
        f.write((json.dumps(record) + "\n").encode())
        f.flush()
        os.fsync(f.fileno())


def _run_info(checkpoint: str) -> dict[str, Any]:
    from biroad.policies.checkpoint import resolve_checkpoint

    ckpt = resolve_checkpoint(checkpoint)
    meta = json.loads((ckpt / "meta.json").read_text())
    train = meta.get("train_config", {})
    tasks = None
    run_cfg = ckpt.parent.parent / "config.json"
    if run_cfg.is_file():
        per_task = json.loads(run_cfg.read_text()).get("dataset", {}).get("per_task", {})
        tasks = list(dict.fromkeys(k.split("/")[0] for k in per_task)) or None
    tasks = tasks or train.get("tasks") or None  # a checkpoint outside its run (a shipped one)
    return {
        "checkpoint": str(ckpt),
        "method": meta.get("method"),
        "composition": train.get("composition"),
        "seed": train.get("seed", 0),
        "tasks": tasks,
        "step": meta.get("step"),
    }


def _claim(out: Path, info: dict[str, Any], cfg: EvalConfig) -> None:
    """Write ``out/eval.json`` (what produces the records), or refuse to add to another policy's records."""
    setup = {
        "checkpoint": str(Path(info["checkpoint"]).resolve()),
        "step": info["step"],
        "inference": dict(cfg.inference),
        "max_steps": cfg.max_steps,
    }
    path = out / SETUP_FILE
    if path.is_file():
        old = json.loads(path.read_text())
        diff = sorted(k for k in setup if old.get(k) != setup[k])
        if diff:
            theirs = ", ".join(f"{k}={old.get(k)!r}" for k in diff)
            ours = ", ".join(f"{k}={setup[k]!r}" for k in diff)
            raise ValueError(
                f"{out} holds the episodes of another evaluation ({theirs}; this one has {ours}); "
                "give another --out, or repeat that evaluation's settings to resume it"
            )
        return
    atomic_write_text(path, json.dumps(setup, indent=2) + "\n")


def _note_code(out: Path) -> None:
    """Add this process's commit to ``out/eval.json``'s ``codes`` and its platform to ``platforms``
    (``biroad._code.platform_info``): the code and the machine that played episodes here (a folder resumed on other
    code or elsewhere lists each; one older than these records has none, and that is not guessed). With the Ray
    backend the platform is the driver's; its actors' are not recorded."""
    from biroad._code import code_commit, note_platform

    path, code = out / SETUP_FILE, code_commit()
    setup = json.loads(path.read_text())
    codes = list(setup.get("codes") or [])
    noted = {
        **setup,
        "codes": codes if codes[-1:] == [code] else [*codes, code],
        "platforms": note_platform(setup.get("platforms")),
    }
    if noted != setup:
        atomic_write_text(path, json.dumps(noted, indent=2) + "\n")


def evaluation_codes(out: str | Path) -> list[str | None]:
    """The commits whose code played the episodes of an evaluation folder, in order (empty when not recorded)."""
    path = Path(out) / SETUP_FILE
    return list(json.loads(path.read_text()).get("codes") or []) if path.is_file() else []


def evaluation_platforms(out: str | Path) -> list[dict[str, Any]]:
    """The platforms (``biroad._code.platform_info``) that played the episodes of an evaluation folder, in order
    (empty when not recorded)."""
    path = Path(out) / SETUP_FILE
    return list(json.loads(path.read_text()).get("platforms") or []) if path.is_file() else []


def evaluate(cfg: EvalConfig) -> Results:
    """Evaluate (or resume evaluating) a checkpoint; returns the results (also in ``out/results.json``)."""
    from biroad.data.seeds import eval_episodes
    from biroad.policies.checkpoint import load_config
    from biroad.sim import get_task

    if cfg.backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {cfg.backend!r}")
    info = _run_info(cfg.checkpoint)
    tasks = list(cfg.tasks or info["tasks"] or [])
    if not tasks:
        raise ValueError("no tasks to evaluate: pass tasks (the checkpoint does not record its training tasks)")
    for t in tasks:
        get_task(t)
    method = cfg.method or info["method"] or "policy"
    composition = cfg.composition or info["composition"] or "unknown"
    train_seed = cfg.train_seed if cfg.train_seed is not None else int(info["seed"])
    load_config(info["checkpoint"], inference=cfg.inference)  # a wrong setting fails here, not in the workers
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    _claim(out, info, cfg)
    records_path = out / EPISODES_FILE
    records = read_records(records_path)
    _drop_torn_tail(records_path)
    done = {(r["task"], r["role_config"], r["seed"]) for r in records}
    jobs = []
    for task in tasks:
        for rc in ROLE_CONFIGS:
            for i, seed in enumerate(eval_episodes(task, rc, cfg.episodes)):
                if (task, rc, seed) in done:
                    continue
                video = str(out / "videos" / f"{task}_{rc}_{seed}.mp4") if i < cfg.videos else None
                jobs.append((task, rc, seed, video))
    bar = None
    if cfg.progress and jobs:
        bar = progress_bar(total=len(jobs) + len(done), initial=len(done), desc=f"eval {method}", unit="ep")
    runner_args = (info["checkpoint"], dict(cfg.inference), cfg.max_steps, cfg.video_camera)

    def record(rec: dict[str, Any]) -> None:
        _append(records_path, rec)
        records.append(rec)
        if bar is not None:
            bar.update(1)

    if jobs and cfg.backend == "ray":
        for rec in _run_on_ray(jobs, runner_args, cfg):
            record(rec)
    elif jobs and cfg.workers > 1:
        with ProcessPoolExecutor(
            cfg.workers, mp_context=mp.get_context("spawn"), initializer=_init_worker, initargs=runner_args
        ) as pool:
            for fut in as_completed([pool.submit(_run_in_worker, *job) for job in jobs]):
                record(fut.result())
    elif jobs:
        runner = _load_runner(*runner_args)
        try:
            for task, rc, seed, video in jobs:
                record(runner.run(task, rc, seed, video=video))
        finally:
            runner.close()
    if bar is not None:
        bar.close()
    if jobs:
        _note_code(out)
    results = records_to_results(
        records,
        method=method,
        composition=composition,
        train_seed=train_seed,
        tasks=tasks,
        episodes=cfg.episodes,
        meta={"checkpoint": info["checkpoint"], "step": info["step"], "inference": dict(cfg.inference), **cfg.extra},
    )
    results.save(out / RESULTS_FILE, overwrite=True)  # derived from episodes.jsonl, rebuilt every run
    return results


def records_to_results(
    records: list[dict[str, Any]],
    *,
    method: str,
    composition: str,
    train_seed: int,
    tasks: list[str],
    episodes: int,
    meta: dict[str, Any] | None = None,
) -> Results:
    """Group episode records into a ``Results`` (only the evaluation seeds asked for, in seed order)."""
    from biroad.data.seeds import eval_episodes

    by_key = {(r["task"], r["role_config"], r["seed"]): r for r in records}
    results = Results(methods=[method], tasks=tasks)
    for task in tasks:
        for rc in ROLE_CONFIGS:
            eps = [by_key[(task, rc, s)] for s in eval_episodes(task, rc, episodes) if (task, rc, s) in by_key]
            if not eps:
                continue
            results.add(
                method,
                composition,
                task,
                rc,
                train_seed=train_seed,
                meta=meta or {},
                episodes=[{k: r[k] for k in ("seed", "success", "steps", "failure_reason", "seconds")} for r in eps],
            )
    return results
