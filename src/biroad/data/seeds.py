"""Episode seeds: disjoint, documented ranges per split and role configuration.

Every episode is determined by ``(task, role_config, seed)``. The ranges below never overlap, so no
validation or evaluation scene is ever trained on::

    split        base                    reversed
    train        100_000 - 199_999       200_000 - 299_999
    val          300_000 - 309_999       310_000 - 319_999
    eval         900_000 - 900_999       910_000 - 910_999

The same ranges serve every task family (the task's name is mixed into the episode's random stream,
so two families never share a scene).

**Replacement rule** (collection). The ``k``-th episode of a split is the ``k``-th seed of its range on
which the scripted expert succeeds: seeds are tried in increasing order, a failed seed is recorded and
skipped. The training pool and the validation set are therefore prefixes of their ranges' successful
seeds, whatever the number of workers.

**Evaluation** uses the first ``n`` seeds of the eval range as they are (no expert filtering): the
same held-out episodes for every method.
"""

from __future__ import annotations

from biroad.roles import BASE, REVERSED, check_role_config

TRAIN, VAL, EVAL = "train", "val", "eval"
SPLITS: tuple[str, ...] = (TRAIN, VAL, EVAL)

SEED_RANGES: dict[str, dict[str, range]] = {
    TRAIN: {BASE: range(100_000, 200_000), REVERSED: range(200_000, 300_000)},
    VAL: {BASE: range(300_000, 310_000), REVERSED: range(310_000, 320_000)},
    EVAL: {BASE: range(900_000, 901_000), REVERSED: range(910_000, 911_000)},
}
DEFAULT_EVAL_EPISODES = 50  # per task and configuration (the paper's protocol)


def seed_range(split: str, role_config: str) -> range:
    """The seeds of ``split`` ("train", "val", "eval") for ``role_config``."""
    if split not in SEED_RANGES:
        raise ValueError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
    return SEED_RANGES[split][check_role_config(role_config)]


def eval_episodes(task: str, role_config: str, n: int = DEFAULT_EVAL_EPISODES) -> list[int]:
    """The fixed evaluation seeds of ``task`` in ``role_config``: the first ``n`` of the eval range."""
    from biroad.sim.tasks import get_task

    get_task(task)  # an unknown task name is an error, with the known ones listed
    rng = seed_range(EVAL, role_config)
    if not 1 <= n <= len(rng):
        raise ValueError(f"n must be in [1, {len(rng)}], got {n}")
    return list(rng[:n])


def split_of_seed(seed: int) -> tuple[str, str] | None:
    """``(split, role_config)`` whose range holds ``seed``, or None."""
    for split, by_cfg in SEED_RANGES.items():
        for cfg, rng in by_cfg.items():
            if seed in rng:
                return split, cfg
    return None
