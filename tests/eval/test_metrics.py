"""Tests of the role-balanced metrics and their intervals."""

from __future__ import annotations

import numpy as np
import pytest

from biroad.eval.metrics import METRIC_NAMES, role_metrics, task_pair_metrics, wilson_interval
from tests.helpers import PAPER_PER_TASK, PAPER_ROWS, PAPER_TASKS


def test_reproduces_the_paper_row_for_3dfa_at_95_5():
    m = role_metrics(dict(zip(PAPER_TASKS, PAPER_PER_TASK[("3DFA", "95_5")], strict=True)))
    got = [f"{m.base:.2f}", f"{m.rev:.2f}", f"{m.mean:.2f}", f"{m.hm:.2f}", f"{m.worst:.2f}", f"{m.gap:.2f}"]
    assert got == ["81.25", "50.00", "65.62", "56.56", "46.75", "37.75"]
    assert m.per_task["lift_laptop"].hm == pytest.approx(2 * 100 * 20 / 120)
    assert m.per_task["lift_laptop"].gap == 80 and m.per_task["lift_laptop"].worst == 20
    assert m.ci == {}


@pytest.mark.parametrize("key", sorted(PAPER_ROWS))
def test_reproduces_every_3dfa_row_of_the_paper(key):
    m = role_metrics(dict(zip(PAPER_TASKS, PAPER_PER_TASK[key], strict=True)))
    assert [round(m.value(n), 2) for n in METRIC_NAMES] == pytest.approx(PAPER_ROWS[key], abs=0.006)


def test_definitions_on_a_hand_example():
    m = role_metrics({"a": (80, 20), "b": (0, 0), "c": (50, 100)})
    assert m.base == pytest.approx(130 / 3)
    assert m.rev == pytest.approx(40)
    assert m.mean == pytest.approx((50 + 0 + 75) / 3)
    assert m.hm == pytest.approx((2 * 80 * 20 / 100 + 0 + 2 * 50 * 100 / 150) / 3)
    assert m.per_task["b"].hm == 0  # both zero -> HM defined as 0
    assert m.worst == pytest.approx((20 + 0 + 50) / 3)
    assert m.gap == pytest.approx((60 + 0 + 50) / 3)
    assert list(m.per_task) == ["a", "b", "c"]


def test_task_pair_metrics_vectorised():
    out = task_pair_metrics(np.array([0.0, 100.0, 40.0]), np.array([0.0, 0.0, 60.0]))
    np.testing.assert_allclose(out["hm"], [0.0, 0.0, 48.0])
    np.testing.assert_allclose(out["gap"], [0.0, 100.0, 20.0])


def test_wilson_known_values():
    ci = wilson_interval(0, 10)
    assert ci.low == 0 and ci.high == pytest.approx(27.75, abs=0.01)
    ci = wilson_interval(5, 10)
    assert (ci.low, ci.high) == pytest.approx((23.66, 76.34), abs=0.01)
    ci = wilson_interval(50, 50)
    assert ci.high == 100 and ci.low == pytest.approx(92.87, abs=0.01)
    # 50 episodes at 50% leave about +-14 points
    ci = wilson_interval(25, 50)
    assert ci.high - 50 == pytest.approx(13.4, abs=0.3)
    with pytest.raises(ValueError):
        wilson_interval(3, 0)


def test_wilson_coverage_is_close_to_nominal():
    rng = np.random.default_rng(1)
    for p in (0.1, 0.5, 0.85):
        k = rng.binomial(50, p, size=4000)
        hits = 0
        for ki in k:
            ci = wilson_interval(int(ki), 50)
            hits += ci.low <= 100 * p <= ci.high
        assert 0.92 <= hits / len(k) <= 0.98, (p, hits / len(k))


def _outcomes(rng, rates, n=50):
    return {t: (rng.random(n) < b / 100, rng.random(n) < r / 100) for t, (b, r) in rates.items()}


def test_outcomes_give_rates_and_intervals():
    per_task = {"a": ([1] * 30 + [0] * 20, [True] * 10 + [False] * 40), "b": ([1, 1, 0, 0], [0, 0, 0, 1])}
    m = role_metrics(per_task)
    assert m.per_task["a"].base == 60 and m.per_task["a"].rev == 20
    assert m.per_task["b"].base == 50 and m.per_task["b"].rev == 25
    assert m.per_task["a"].n_base == 50 and m.per_task["b"].n_rev == 4
    assert m.base == pytest.approx(55)
    for name in METRIC_NAMES:
        ci = m.ci[name]
        assert ci.low <= m.value(name) <= ci.high, name
    assert m.per_task["a"].ci["base"] == wilson_interval(30, 50)
    assert set(m.per_task["a"].ci) == set(METRIC_NAMES)


def test_bootstrap_is_deterministic_and_seeded():
    rng = np.random.default_rng(0)
    per_task = _outcomes(rng, {"a": (80, 30), "b": (50, 50), "c": (90, 10)})
    a, b = role_metrics(per_task, seed=3), role_metrics(per_task, seed=3)
    assert a.ci == b.ci
    assert role_metrics(per_task, seed=4).ci != a.ci


def test_more_episodes_narrow_the_interval():
    rng = np.random.default_rng(0)
    rates = {t: (70, 40) for t in "abcd"}
    narrow = role_metrics(_outcomes(rng, rates, n=400)).ci["mean"]
    wide = role_metrics(_outcomes(rng, rates, n=25)).ci["mean"]
    assert (narrow.high - narrow.low) < 0.5 * (wide.high - wide.low)


def test_bootstrap_interval_covers_the_true_mean():
    rng = np.random.default_rng(7)
    true = {
        t: (b, r)
        for t, b, r in zip("abcdefgh", [90, 80, 60, 50, 70, 30, 95, 55], [40, 20, 60, 75, 10, 35, 80, 50], strict=True)
    }
    true_mean = float(np.mean([(b + r) / 2 for b, r in true.values()]))
    hits = 0
    trials = 200
    for i in range(trials):
        ci = role_metrics(_outcomes(rng, true), n_bootstrap=400, seed=i).ci["mean"]
        hits += ci.low <= true_mean <= ci.high
    assert 0.88 <= hits / trials <= 0.99, hits / trials


def test_several_training_seeds():
    # Two training seeds that disagree strongly: the point estimate is the mean over seeds, and the
    # interval (which resamples seeds) is wider than when both seeds agree.
    good, bad = [1] * 45 + [0] * 5, [1] * 5 + [0] * 45
    disagree = role_metrics({"a": ([good, bad], [good, bad]), "b": ([good, bad], [good, bad])})
    agree_mid = [1] * 25 + [0] * 25
    agree = role_metrics(
        {
            "a": ([agree_mid, agree_mid], [agree_mid, agree_mid]),
            "b": ([agree_mid, agree_mid], [agree_mid, agree_mid]),
        }
    )
    assert disagree.n_seeds == 2 and disagree.mean == pytest.approx(50)
    assert disagree.per_task["a"].n_base == 100
    w_dis = disagree.ci["mean"].high - disagree.ci["mean"].low
    w_agr = agree.ci["mean"].high - agree.ci["mean"].low
    assert w_dis > 2 * w_agr
    # per-seed metrics are averaged: HM of each seed (both configs equal) is the seed's rate
    assert disagree.hm == pytest.approx(50)


@pytest.mark.parametrize(
    ("per_task", "match"),
    [
        ({}, "non-empty"),
        ({"a": (120, 50)}, r"\[0, 100\]"),
        ({"a": (50,)}, "pair"),
        ({"a": (50, 40), "b": ([1, 0], [1, 1])}, "not a mix"),
        ({"a": ([1, 2], [1, 0])}, "0/1"),
        ({"a": ([[1, 0], [1, 1]], [1, 0])}, "same number of training seeds"),
        ({"a": ([], [1])}, "no episode"),
    ],
)
def test_bad_input_is_explained(per_task, match):
    with pytest.raises(ValueError, match=match):
        role_metrics(per_task)


def test_fraction_instead_of_percent_hint():
    with pytest.raises(ValueError, match="multiplied by 100"):
        role_metrics({"a": (0.5, -0.2)})
