"""Where a policy leaves the expert's path: teacher-forced against closed-loop keypose errors.

Offline errors (``biroad keypose-errors``) score a policy on the expert's own observations; in an episode
the policy sees the states its own keyposes led to. ``closed_loop_drift`` runs both on the same evaluation
episode: for each step ``k`` it predicts from the expert's observation ``k`` (teacher-forced) and from the
closed loop's observation ``k``, and compares both with the expert's keypose ``k``; it also measures how
far the arms have drifted from where the expert had them. A policy that is right teacher-forced and
wrong in closed loop has not learnt to act from states a little off the expert's path (what recovery
demonstrations, ``biroad collect --perturb``, are for)::

    rows = closed_loop_drift(load_policy("runs/x"), "take_tray_out_of_oven", "base", episodes=5)
    print(drift_table(rows))

``expert_handoff`` asks the other question, where it fails: the scripted expert plays the first ``k`` keyposes of
an evaluation episode and the policy the rest, for several ``k``. Success jumps at the keypose the policy cannot
do itself (``biroad handoff``)::

    rows = expert_handoff(load_policy("runs/x"), "take_shoes_out_of_box", "base", expert_steps=[0, 8, 9, 11])
    print(handoff_table(rows))

``first_moves`` asks who does what: where each arm is sent first in an evaluation episode, against the
expert's first keypose for that arm and for the other. An arm sent nearer the other arm's target than its own is
doing the other's part, as a policy that learnt "the left arm opens" from base-heavy data does in a reversed
episode (``biroad roles``)::

    rows = first_moves(load_policy("runs/x"), "put_bottle_in_fridge", "reversed", episodes=10)
    print(first_moves_table(rows))

``first_grasps`` asks where each arm takes hold: in an evaluation episode (``EpisodeRunner``'s, the evaluation's own),
where each arm is first sent with its gripper closed, against the expert's grasp with that arm (the keypose after
which it first holds something), whether the grasp took, and whether the episodes in which every grasp took are
those that succeed (``biroad grasps``)::

    rows = first_grasps(load_policy("runs/x"), "sweep_to_dustpan", "reversed", episodes=20)
    print(first_grasps_table(rows))

For a policy that points at positions (the flow actor's ``position_anchor``), ``closed_loop_drift``'s rows also
split each prediction's position into its anchor and the offset added to it, and ``offset_binding`` asks of the
reversed configuration whether an arm's offset is its own base one or that of the role it now has
(``biroad pointing``)::

    rows = closed_loop_drift(load_policy("runs/x"), "sweep_to_dustpan", "reversed", episodes=10, max_steps=4)
    print(pointing_table(rows))

The closed loop uses the evaluation's seeds, noise and step limit, so it is the episode ``biroad eval``
rolls out. Steps are compared by index: once a closed loop repeats or skips a keypose, its later steps no
longer line up with the expert's. Each row therefore also names the expert step whose keypose the closed-loop
prediction is nearest to (``nearest_step``): where that is not the row's own step, the loop is behind or
ahead of the expert, and the distance to the nearest keypose says how far off it is in that phase.
"""

from __future__ import annotations

import contextlib
import warnings
from collections import Counter, defaultdict
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from functools import partial
from typing import Any

import numpy as np

from biroad.constants import DEFAULT_MAX_STEPS
from biroad.eval.rollout import EpisodeRunner, predict_chunk, predict_keypose
from biroad.roles import ARMS

__all__ = [
    "DriftStep",
    "FirstClosed",
    "FirstGrasp",
    "FirstMove",
    "Handoff",
    "closed_loop_drift",
    "drift_table",
    "expert_handoff",
    "first_grasps",
    "first_grasps_table",
    "first_moves",
    "first_moves_table",
    "handoff_table",
    "offset_binding",
    "pointing_offsets",
    "pointing_table",
]


Offset = tuple[float, float, float]


@dataclass(frozen=True)
class DriftStep:
    """Step ``step`` of one episode; distances are per arm (left, right), cm."""

    task: str
    role_config: str
    seed: int
    step: int
    teacher_forced_cm: tuple[float, float]  # prediction from the expert's observation vs the expert's keypose
    closed_loop_cm: tuple[float, float]  # prediction from the closed loop's observation vs the expert's keypose
    arm_drift_cm: tuple[float, float]  # the closed loop's arm positions vs the expert's, when predicting
    # the same two predictions' rotation errors, degrees: a keypose right in position can be turned half a turn
    teacher_forced_deg: tuple[float, float] = (float("nan"), float("nan"))
    closed_loop_deg: tuple[float, float] = (float("nan"), float("nan"))
    nearest_step: int = -1  # the expert's step whose keypose position the closed-loop prediction is nearest
    nearest_cm: float = float("nan")  # and the worse arm's distance to it
    # after the step: whether each arm (left, right) holds something, in the closed loop and in the expert's run
    # (a grasp that did not take shows here before it shows in the distances)
    holding: tuple[bool, bool] = (False, False)
    expert_holding: tuple[bool, bool] = (False, False)
    # for a policy that points at positions (the flow actor's ``position_anchor``), per prediction and arm: its
    # anchor minus the expert's keypose, and the offset the head adds to it, x / y / z (world), cm; else None
    teacher_forced_anchor_cm: tuple[Offset, Offset] | None = None
    teacher_forced_offset_cm: tuple[Offset, Offset] | None = None
    closed_loop_anchor_cm: tuple[Offset, Offset] | None = None
    closed_loop_offset_cm: tuple[Offset, Offset] | None = None

    DISTANCES = ("teacher_forced_cm", "closed_loop_cm", "arm_drift_cm")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Handoff:
    """The episodes of one task and configuration in which the expert played the first ``expert_steps``
    keyposes (or all of its own, when it has fewer) and the policy the rest."""

    task: str
    role_config: str
    expert_steps: int
    seeds: tuple[int, ...]
    successes: tuple[bool, ...]  # per seed

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class FirstMove:
    """The first keypose of one evaluation episode; distances are per arm (left, right), cm."""

    task: str
    role_config: str
    seed: int
    own_cm: tuple[float, float]  # each arm's position against the expert's first keypose for that arm
    other_cm: tuple[float, float]  # and against the expert's first keypose for the other arm
    targets_apart_cm: float  # the expert's two first positions from each other

    @property
    def takes_other_part(self) -> tuple[bool, bool]:
        """Per arm: sent nearer the other arm's first target than to its own."""
        return self.other_cm[0] < self.own_cm[0], self.other_cm[1] < self.own_cm[1]

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "takes_other_part": self.takes_other_part}


@dataclass(frozen=True)
class FirstGrasp:
    """Where each arm (left, right) is first sent with its gripper closed in the closed loop of one evaluation
    episode, against where the same arm first takes hold of something in the expert's run of it. ``None`` for an
    arm that is never sent closed (``step``) or that never holds anything in the expert's run (``expert_step``: an
    arm the expert keeps closed on nothing is no grasp)."""

    task: str
    role_config: str
    seed: int
    step: tuple[int | None, int | None]  # the closed loop's first step that sends each arm closed
    expert_step: tuple[int | None, int | None]  # the expert's first step after which the arm holds something
    offset_cm: tuple[Offset | None, Offset | None]  # that keypose's position minus the expert's, x / y / z (world)
    holds: tuple[bool, bool]  # after that step, whether the arm holds something: the grasp took
    success: bool  # the closed-loop episode (the evaluation's)
    failure_reason: str | None = None

    @property
    def distance_cm(self) -> tuple[float | None, float | None]:
        d = [None if o is None else float(np.linalg.norm(o)) for o in self.offset_cm]
        return d[0], d[1]

    @property
    def grasps_took(self) -> bool:
        """Every arm that takes hold in the expert's run held something after its first closed keypose."""
        return all(self.holds[i] for i in (0, 1) if self.expert_step[i] is not None)

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "distance_cm": self.distance_cm, "grasps_took": self.grasps_took}


def _closed(keypose: np.ndarray, arm: int) -> bool:
    """Whether ``keypose`` sends ``arm``'s gripper closed (the executor's rule: open above 0.5)."""
    return not keypose[arm, 7] > 0.5


class FirstClosed:
    """An episode's ``on_step`` (``EpisodeRunner.run``): per arm, the first step that sends it closed (``step``),
    where to (``at``), and whether it then held something (``holds``)."""

    def __init__(self) -> None:
        self.step: list[int | None] = [None, None]
        self.at: list[np.ndarray] = [np.zeros(3), np.zeros(3)]
        self.holds = [False, False]

    def __call__(self, k: int, sent: np.ndarray, obs: dict[str, np.ndarray], info: dict[str, Any]) -> None:
        for i, held in enumerate(_holds(obs)):
            if self.step[i] is None and _closed(sent, i):
                self.step[i], self.at[i], self.holds[i] = k, sent[i, :3], held


def first_grasps(
    policy: Any, task: str, role_config: str, *, episodes: int = 10, max_steps: int = DEFAULT_MAX_STEPS
) -> list[FirstGrasp]:
    """Where ``policy`` first closes each arm's gripper in the first ``episodes`` evaluation episodes of ``task`` /
    ``role_config`` (the evaluation's closed loop: its seeds, noise and step limit), against the expert's first
    grasp of that arm (the keypose after which it first holds something), and whether the policy's took. Episodes
    the expert fails are left out with a warning."""
    runner, expert_env = EpisodeRunner(policy, max_steps=max_steps), _env(policy, task, role_config)
    rows: list[FirstGrasp] = []
    try:
        for seed, expert in _expert_paths(task, role_config, episodes, expert_env):
            first = FirstClosed()
            episode = runner.run(task, role_config, seed, on_step=first)
            step, at, holds = first.step, first.at, first.holds
            held_by_expert = [_holds(o) for o in expert.observations[1:]]  # after each of its steps
            expert_step = [next((k for k, h in enumerate(held_by_expert) if h[i]), None) for i in (0, 1)]
            offset: list[Offset | None] = [None, None]
            for i in (0, 1):
                if step[i] is not None and (e := expert_step[i]) is not None:
                    d = (at[i] - expert.keyposes[e][i, :3]) * 100
                    offset[i] = (float(d[0]), float(d[1]), float(d[2]))
            rows.append(
                FirstGrasp(
                    task=task,
                    role_config=role_config,
                    seed=int(seed),
                    step=(step[0], step[1]),
                    expert_step=(expert_step[0], expert_step[1]),
                    offset_cm=(offset[0], offset[1]),
                    holds=(holds[0], holds[1]),
                    success=episode["success"],
                    failure_reason=episode["failure_reason"],
                )
            )
    finally:
        runner.close()
        expert_env.close()
    return rows


def _by_task_config(rows: Sequence[Any]) -> dict[tuple[str, str], list[Any]]:
    """Rows grouped by their task and configuration, in the order they first appear."""
    groups: dict[tuple[str, str], list[Any]] = defaultdict(list)
    for r in rows:
        groups[(r.task, r.role_config)].append(r)
    return groups


def first_grasps_table(rows: list[FirstGrasp]) -> str:
    """A Markdown table, one row per task and configuration: per arm, how many episodes sent it closed and held
    something after, the median offset of that keypose from the expert's grasp; and success in the episodes whose
    grasps all took against the others."""
    lines = [
        "| task / config | episodes | left: closes / holds | left: offset x, y, z / distance, cm | right: closes / "
        "holds | right: offset x, y, z / distance, cm | success: every grasp took | the others |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (task, rc), group in _by_task_config(rows).items():
        cells = []
        for i in (0, 1):
            closes = sum(r.step[i] is not None for r in group)
            held = sum(r.step[i] is not None and r.holds[i] for r in group)
            offsets = [r.offset_cm[i] for r in group if r.offset_cm[i] is not None]
            if offsets:
                med, dist = np.median(offsets, axis=0), np.median([np.linalg.norm(o) for o in offsets])
                where = f"{med[0]:+.1f}, {med[1]:+.1f}, {med[2]:+.1f} / {dist:.1f}"
            else:
                where = "—"
            cells += [f"{closes} / {held}", where]
        took = [r.success for r in group if r.grasps_took]
        not_took = [r.success for r in group if not r.grasps_took]
        lines.append(
            f"| {task} / {rc} | {len(group)} | {' | '.join(cells)} | {sum(took)} / {len(took)} | "
            f"{sum(not_took)} / {len(not_took)} |"
        )
    lines += [
        "",
        "per arm: episodes in which the closed loop sends it closed / in which it then holds something (the grasp "
        "took); the median position of that keypose minus the expert's first grasp with that arm (world frame); and "
        "successes / episodes among those in which every arm that grasps in the expert's run held something after "
        "its first closed keypose, and among the others",
    ]
    return "\n".join(lines)


def first_moves(policy: Any, task: str, role_config: str, *, episodes: int = 10) -> list[FirstMove]:
    """Where ``policy`` sends each arm first in the first ``episodes`` evaluation episodes of ``task`` /
    ``role_config`` (the evaluation's observation, noise and seed), against the expert's first keypose of each
    arm: which arm takes which part. Episodes the expert fails are left out with a warning."""
    from biroad import constants as C

    env, expert_env = _envs(policy, task, role_config, max_steps=1)
    rows: list[FirstMove] = []
    try:
        for seed, expert in _expert_paths(task, role_config, episodes, expert_env):
            obs, _ = env.reset(seed=seed)
            policy.reset()
            sent = predict_keypose(policy, obs, [obs[C.PROPRIO]] * policy.nhist, expert.instruction, seed, 0)
            target = expert.keyposes[0]
            rows.append(
                FirstMove(
                    task=task,
                    role_config=role_config,
                    seed=int(seed),
                    own_cm=_cm(sent[:, :3] - target[:, :3]),
                    other_cm=_cm(sent[:, :3] - target[::-1, :3]),
                    targets_apart_cm=float(np.linalg.norm(target[0, :3] - target[1, :3]) * 100),
                )
            )
    finally:
        env.close()
        expert_env.close()
    return rows


def first_moves_table(rows: list[FirstMove]) -> str:
    """A Markdown table, one row per task and configuration: medians over episodes, and how many episodes sent
    each arm nearer the other arm's first target than its own."""
    lines = [
        "| task / config | episodes | left: own / other's target, cm | right: own / other's, cm | targets apart, cm "
        "| left takes the right's part | right takes the left's part |",
        "|---|---|---|---|---|---|---|",
    ]
    for (task, rc), group in _by_task_config(rows).items():
        med = {k: np.median([getattr(r, k) for r in group], axis=0) for k in ("own_cm", "other_cm")}
        takes = np.array([r.takes_other_part for r in group]).sum(0)
        n = len(group)
        lines.append(
            f"| {task} / {rc} | {n} | {med['own_cm'][0]:.1f} / {med['other_cm'][0]:.1f} | {med['own_cm'][1]:.1f} / "
            f"{med['other_cm'][1]:.1f} | {np.median([r.targets_apart_cm for r in group]):.1f} | {takes[0]} / {n} | "
            f"{takes[1]} / {n} |"
        )
    lines += [
        "",
        "each arm's first keypose (medians over episodes) against the expert's first keypose for it and for the other "
        "arm; an arm nearer the other's target does the other's part (a policy that plays the base roles in reversed "
        "episodes). One keypose: a policy may still correct itself later",
    ]
    return "\n".join(lines)


def _expert_paths(task: str, role_config: str, episodes: int, env: Any):
    """The expert's run of each of the first ``episodes`` evaluation episodes it succeeds in; those it fails
    have no path to follow and are left out with a warning (rare: the evaluation seeds are not filtered)."""
    from biroad import sim
    from biroad.data.seeds import eval_episodes

    for seed in eval_episodes(task, role_config, episodes):
        expert = sim.run_expert(task, role_config=role_config, seed=seed, env=env)
        if expert.success:
            yield int(seed), expert
        else:
            warnings.warn(
                f"{task} / {role_config} seed {seed}: the expert fails this episode, so it is not compared",
                stacklevel=3,
            )


def _envs(policy: Any, task: str, role_config: str, max_steps: int) -> tuple[Any, Any]:
    """The evaluation's environment (its step limit) and one for the expert (the expert's own limit)."""
    return _env(policy, task, role_config, max_steps=max_steps), _env(policy, task, role_config)


def _env(policy: Any, task: str, role_config: str, **kw: Any) -> Any:
    """An environment that observes what ``policy`` reads (``kw``: e.g. ``max_steps``)."""
    from biroad.sim import make

    spec = policy.data_spec
    return make(
        task,
        role_config=role_config,
        cameras=spec.cameras,
        image_size=spec.image_size,
        point_cloud=spec.point_cloud,
        **kw,
    )


def expert_handoff(
    policy: Any,
    task: str,
    role_config: str,
    *,
    expert_steps: Sequence[int],
    episodes: int = 20,
    max_steps: int = DEFAULT_MAX_STEPS,
) -> list[Handoff]:
    """Success of ``policy`` on the first ``episodes`` evaluation episodes of ``task`` / ``role_config`` when
    the scripted expert plays each episode's first ``k`` keyposes, for each ``k`` of ``expert_steps``; the
    policy plays on from the state the expert left, with its history, up to ``max_steps`` keyposes in all
    (the evaluation's seeds, flow noise and step limit). ``k = 0`` is the evaluation itself; a ``k`` at or
    past the expert's length replays the whole expert."""
    from biroad import constants as C

    ks = [int(k) for k in expert_steps]
    if not ks or any(k < 0 for k in ks) or len(set(ks)) != len(ks):
        raise ValueError(f"expert_steps must be distinct keypose counts >= 0, e.g. [0, 4, 8]; got {list(expert_steps)}")
    env, expert_env = _envs(policy, task, role_config, max_steps)
    predict = partial(predict_keypose, policy)
    runs: dict[int, list[tuple[int, bool]]] = {k: [] for k in ks}
    try:
        for seed, expert in _expert_paths(task, role_config, episodes, expert_env):
            instruction = expert.instruction
            for k in ks:
                obs, info = env.reset(seed=seed)
                policy.reset()
                history = [obs[C.PROPRIO]] * policy.nhist
                played = min(k, len(expert.keyposes))
                for step in range(max_steps):
                    action = expert.keyposes[step] if step < played else predict(obs, history, instruction, seed, step)
                    obs, _, terminated, truncated, info = env.step(action)
                    history.append(obs[C.PROPRIO])
                    if terminated or truncated:
                        break
                runs[k].append((seed, bool(info["success"])))
    finally:
        env.close()
        expert_env.close()
    return [Handoff(task, role_config, k, tuple(s for s, _ in runs[k]), tuple(ok for _, ok in runs[k])) for k in ks]


def handoff_table(rows: list[Handoff]) -> str:
    """A Markdown table per task: successes per number of expert keyposes (rows) and configuration."""
    by_task: dict[str, dict[tuple[int, str], Handoff]] = defaultdict(dict)
    for r in rows:
        by_task[r.task][(r.expert_steps, r.role_config)] = r
    lines = []
    for task, cells in by_task.items():
        configs = list(dict.fromkeys(rc for _, rc in cells))
        lines += [f"{task}: success when the expert plays the first k keyposes and the policy the rest", ""]
        lines += ["| k | " + " | ".join(configs) + " |", "|---|" + "---|" * len(configs)]
        for k in sorted({k for k, _ in cells}):
            out = []
            for rc in configs:
                r = cells.get((k, rc))
                n = len(r.seeds) if r else 0
                out.append(f"{sum(r.successes)} / {n} ({100 * sum(r.successes) / n:.0f}%)" if n else "-")
            lines.append(f"| {k} | " + " | ".join(out) + " |")
        lines.append("")
    lines.append(
        "k = 0 is the evaluation itself; success that jumps between two k is the keypose the policy cannot play "
        "from the expert's state"
    )
    return "\n".join(lines)


def closed_loop_drift(
    policy: Any, task: str, role_config: str, *, episodes: int = 5, max_steps: int = DEFAULT_MAX_STEPS
) -> list[DriftStep]:
    """Teacher-forced and closed-loop errors of ``policy`` at every step of the first ``episodes``
    evaluation episodes of ``task`` / ``role_config`` (rows stop where the closed loop or the expert ends; an
    episode the expert itself fails has no path to compare with and is left out with a warning)."""
    from biroad import constants as C

    env, expert_env = _envs(policy, task, role_config, max_steps)
    predict = partial(predict_keypose, policy)
    rows: list[DriftStep] = []
    points = getattr(getattr(policy, "config", None), "position_anchor", False)
    try:
        with policy.pointing() if points else contextlib.nullcontext({}) as pointed:
            for seed, expert in _expert_paths(task, role_config, episodes, expert_env):
                seen, instruction = [o[C.PROPRIO] for o in expert.observations], expert.instruction
                obs, _ = env.reset(seed=seed)
                policy.reset()
                history = [obs[C.PROPRIO]] * policy.nhist
                for k, target in enumerate(expert.keyposes):
                    forced = [seen[0]] * policy.nhist + seen[1 : k + 1]  # the expert's history up to step k
                    teacher = predict_chunk(policy, expert.observations[k], forced, instruction, seed, k)[0]
                    teacher_parts = _pointing_parts(pointed, target)
                    closed = predict(obs, history, instruction, seed, k)
                    closed_parts = _pointing_parts(pointed, target)
                    to_each = np.linalg.norm(closed[None, :, :3] - expert.keyposes[:, :, :3], axis=-1).max(-1) * 100
                    arm_drift = _cm(obs[C.PROPRIO][:, :3] - seen[k][:, :3])  # where the arms are when predicting
                    obs, _, terminated, truncated, _ = env.step(closed)
                    history.append(obs[C.PROPRIO])
                    rows.append(
                        DriftStep(
                            task=task,
                            role_config=role_config,
                            seed=int(seed),
                            step=k,
                            teacher_forced_cm=_cm(teacher[:, :3] - target[:, :3]),
                            closed_loop_cm=_cm(closed[:, :3] - target[:, :3]),
                            teacher_forced_deg=_deg(teacher, target),
                            closed_loop_deg=_deg(closed, target),
                            arm_drift_cm=arm_drift,
                            nearest_step=k if to_each[k] <= to_each.min() else int(to_each.argmin()),  # ties: own
                            nearest_cm=float(to_each.min()),
                            holding=_holds(obs),
                            expert_holding=_holds(expert.observations[k + 1]),
                            teacher_forced_anchor_cm=teacher_parts[0],
                            teacher_forced_offset_cm=teacher_parts[1],
                            closed_loop_anchor_cm=closed_parts[0],
                            closed_loop_offset_cm=closed_parts[1],
                        )
                    )
                    if terminated or truncated:
                        break
    finally:
        env.close()
        expert_env.close()
    return rows


def _pointing_parts(pointed: dict[str, Any], target: np.ndarray) -> tuple[Any, Any]:
    """The latest prediction's anchor minus ``target`` (``(2, 8)``) and its offset, per arm (cm, x / y / z); ``None,
    None`` where nothing was recorded (a policy that does not point)."""
    if not pointed:
        return None, None
    anchor, position = (pointed[k][0].double().cpu().numpy() for k in ("anchor", "position"))
    return _offsets(anchor - target[:, :3]), _offsets(position - anchor)


def _offsets(delta: np.ndarray) -> tuple[Offset, Offset]:
    """Per-arm displacements ``(2, 3)``, m -> cm as tuples."""
    (a, b) = (tuple(float(v) * 100 for v in row) for row in delta)
    return (a[0], a[1], a[2]), (b[0], b[1], b[2])


def _holds(obs: dict[str, np.ndarray]) -> tuple[bool, bool]:
    """Whether each arm (left, right) holds something: the last two entries of the observation's state."""
    from biroad import constants as C

    left, right = obs[C.STATE][-2:] > 0.5
    return bool(left), bool(right)


def _cm(delta: np.ndarray) -> tuple[float, float]:
    d = np.linalg.norm(delta, axis=-1) * 100
    return float(d[0]), float(d[1])


def _deg(pred: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """Each arm's rotation error of keyposes ``(2, 8)``, degrees (a quaternion and its negative are one rotation)."""
    q, t = pred[:, 3:7], target[:, 3:7]
    dot = np.abs((q * t).sum(-1)) / (np.linalg.norm(q, axis=-1) * np.linalg.norm(t, axis=-1))
    d = np.degrees(2 * np.arccos(np.clip(dot, 0.0, 1.0)))
    return float(d[0]), float(d[1])


def drift_table(rows: list[DriftStep]) -> str:
    """A Markdown table per task and configuration: per step, medians over episodes of the worse arm."""
    groups: dict[tuple[str, str], dict[int, list[DriftStep]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        groups[(r.task, r.role_config)][r.step].append(r)
    lines = []
    for (task, rc), steps in groups.items():
        n = len({r.seed for rs in steps.values() for r in rs})
        lines += [f"{task} / {rc}: {n} episode(s)", ""]
        lines += [
            "| step | episodes | teacher-forced | closed loop | arm drift | closed loop nearest | holds as the expert |"
        ]
        lines.append("|---|---|---|---|---|---|---|")
        for k in sorted(steps):
            rs = steps[k]
            cells = [f"{np.median([max(getattr(r, f)) for r in rs]):.1f}" for f in DriftStep.DISTANCES]
            for i, f in ((0, "teacher_forced_deg"), (1, "closed_loop_deg")):  # the rotation beside the position
                cells[i] += f" / {np.median([max(getattr(r, f)) for r in rs]):.0f}°"
            near = Counter(r.nearest_step for r in rs).most_common(1)[0][0]
            near_cm = np.median([r.nearest_cm for r in rs])
            same = sum(r.holding == r.expert_holding for r in rs)
            lines.append(
                f"| k{k} | {len(rs)} | " + " | ".join(cells) + f" | k{near} ({near_cm:.1f}) | {same} / {len(rs)} |"
            )
        lines.append("")
    lines.append(
        "cells: median over episodes of the worse arm, cm (and for the two predictions, after the slash, the "
        "worse arm's rotation error, degrees); errors against the expert's keypose at that step. "
        "closed loop nearest: the expert step whose keypose the closed-loop prediction is nearest (most common "
        "over episodes), and the median distance to it; a row whose nearest step is not its own step repeats "
        "or skips a keypose. holds as the expert: episodes in which, after the step, each arm holds something "
        "exactly when the expert's does (a grasp that did not take)"
    )
    return "\n".join(lines)


_PREDICTIONS = ("teacher_forced", "closed_loop")  # the two predictions of a step, as the rows' field names begin
_MIRROR_Y = np.array([1.0, -1.0, 1.0])  # a displacement's mirror image about y = 0


def pointing_offsets(rows: Sequence[DriftStep]) -> dict[tuple[str, str, str, int, int], np.ndarray]:
    """The mean anchor minus the expert's keypose and the mean offset, ``(2, 3)`` cm, over episodes, keyed by (task,
    configuration, prediction: "teacher_forced" | "closed_loop", step, arm); rows without them (a policy that does
    not point) are left out."""
    found: dict[tuple[str, str, str, int, int], list[np.ndarray]] = defaultdict(list)
    for r in rows:
        for mode in _PREDICTIONS:
            anchor, offset = getattr(r, f"{mode}_anchor_cm"), getattr(r, f"{mode}_offset_cm")
            if anchor is None or offset is None:
                continue
            for arm in (0, 1):
                found[r.task, r.role_config, mode, r.step, arm].append(np.array([anchor[arm], offset[arm]]))
    return {key: np.mean(v, axis=0) for key, v in found.items()}


def offset_binding(
    means: dict[tuple[str, str, str, int, int], np.ndarray], *, apart_cm: float = 2.0
) -> dict[tuple[str, str, int, int], tuple[float, float | None]]:
    """Is an arm's offset on the reversed configuration the arm's or its role's? There each arm does the other's
    base part, mirrored about y = 0, so its mean offset can be the same arm's in the base configuration (bound to
    the arm) or the mirror image of the other arm's (bound to the role). Per (task, prediction, step, arm): how far
    apart those two base offsets are (cm) and ``d_arm / (d_arm + d_role)``, the reversed offset's distances to
    each: 0 the arm's, 1 the role's (``None`` where the two are less than ``apart_cm`` apart)."""
    out: dict[tuple[str, str, int, int], tuple[float, float | None]] = {}
    for (task, rc, mode, step, arm), rev in means.items():
        own, other = (means.get((task, "base", mode, step, a)) for a in (arm, 1 - arm))
        if rc != "reversed" or own is None or other is None:
            continue
        own_offset, role_offset = own[1], other[1] * _MIRROR_Y
        apart = float(np.linalg.norm(own_offset - role_offset))
        d_arm, d_role = (float(np.linalg.norm(rev[1] - o)) for o in (own_offset, role_offset))
        out[task, mode, step, arm] = (apart, d_arm / (d_arm + d_role) if apart >= apart_cm else None)
    return out


def pointing_table(rows: list[DriftStep]) -> str:
    """Markdown tables of where a pointing policy's positions come from: per task, configuration, step and arm the
    mean anchor (minus the expert's keypose) and offset of the teacher-forced and the closed-loop prediction; then
    per task, step and arm, the reversed offsets' binding (``offset_binding``)."""
    means = pointing_offsets(rows)
    if not means:
        return "no pointing recorded: the policy does not point at positions (a flow actor with position_anchor does)"
    episodes = Counter((r.task, r.role_config, r.step) for r in rows)
    lines = [
        "| task / config | step | arm | episodes | teacher-forced: anchor − keypose / offset, cm "
        "| closed loop: anchor − keypose / offset, cm |",
        "|---|---|---|---|---|---|",
    ]
    for task, rc, step, arm in sorted({(t, c, k, a) for t, c, _, k, a in means}, key=_pointing_order):
        cells = [
            "—" if (m := means.get((task, rc, mode, step, arm))) is None else f"{_xyz(m[0])} / {_xyz(m[1])}"
            for mode in _PREDICTIONS
        ]
        lines.append(f"| {task} / {rc} | k{step} | {ARMS[arm]} | {episodes[task, rc, step]} | {' | '.join(cells)} |")
    binding = offset_binding(means)
    lines += [
        "",
        "| task | step | arm | base offsets apart (teacher-forced), cm | binding, teacher-forced "
        "| binding, closed loop |",
        "|---|---|---|---|---|---|",
    ]
    for task, step, arm in sorted({(t, k, a) for t, _, k, a in binding}):
        got = [binding.get((task, mode, step, arm)) for mode in _PREDICTIONS]
        apart = next(g[0] for g in got if g is not None)
        cells = ["—" if g is None or g[1] is None else f"{g[1]:.2f}" for g in got]
        lines.append(f"| {task} | k{step} | {ARMS[arm]} | {apart:.1f} | {' | '.join(cells)} |")
    lines += [
        "",
        "means over episodes (world x, y, z): the anchor, the attention-weighted scene point a position is placed "
        "from, minus the expert's keypose, and the offset the head adds to it. binding: on the reversed "
        "configuration, whether an arm's offset is its own base offset (0) or the mirror image of the base offset "
        "of the arm whose role it now has (1); — where the two base offsets are under 2 cm apart",
    ]
    return "\n".join(lines)


def _xyz(v: Sequence[float]) -> str:
    return f"{v[0]:+.1f}, {v[1]:+.1f}, {v[2]:+.1f}"


def _pointing_order(key: tuple[str, str, int, int]) -> tuple[str, int, int, int]:
    task, rc, step, arm = key
    return task, 0 if rc == "base" else 1, step, arm
