"""Paired differences: the same episodes resampled for both methods, so a consistent gain is resolved."""

from __future__ import annotations

import numpy as np
import pytest

from biroad.eval.paired import paired_difference, paired_table
from biroad.eval.results import Results


def _results(gain_episodes: int, seeds=(0, 1)) -> Results:
    rng = np.random.default_rng(0)
    res = Results()
    for s in seeds:
        for task in ("handover", "lift_laptop"):
            for cfg in ("base", "reversed"):
                a = rng.random(50) < 0.5
                b = a.copy()
                b[np.flatnonzero(~a)[:gain_episodes]] = True  # B also wins this many of A's failures
                for method, outcomes in (("A", a), ("B", b)):
                    episodes = [{"seed": 1000 + i, "success": bool(o)} for i, o in enumerate(outcomes)]
                    res.add(method, "95_5", task, cfg, train_seed=s, episodes=episodes)
    return res


def test_a_method_against_itself_differs_by_nothing():
    res = _results(0)
    d = paired_difference(res, "A", "B", "95_5")
    assert all(v == 0 for v in d.diff.values())
    assert all(d.ci[k].low == 0 == d.ci[k].high for k in d.ci)
    assert (d.n_seeds, d.n_episodes) == (2, 200)


def test_a_consistent_gain_on_shared_episodes_is_resolved():
    d = paired_difference(_results(5), "A", "B", "95_5")  # 5 of 50 episodes: +10 points everywhere
    assert d.diff["base"] == pytest.approx(10.0) and d.diff["rev"] == pytest.approx(10.0)
    for k in ("base", "rev", "mean", "worst"):
        assert d.ci[k].low > 0, (k, d.ci[k])  # every resample of the same episodes keeps B ahead
    table = paired_table([d])
    assert "| B − A | 95:5 | +10.00 [" in table


def test_what_cannot_be_paired_is_refused():
    res = _results(0)
    with pytest.raises(ValueError, match="no records of 'C'"):
        paired_difference(res, "A", "C", "95_5")
    with pytest.raises(ValueError, match="no records"):
        paired_difference(res, "A", "B", "50_50")


def test_each_method_is_paired_with_the_base_its_label_names():
    from biroad.eval.paired import base_pairs, paired_against_bases

    methods = ["DP3", "3DFA", "3DFA + BiRoAD", "3DFA + BiRoAD (late)", "π0 (x)", "π0 (x) + BiRoAD", "ACT + y"]
    assert base_pairs(methods) == [
        ("3DFA", "3DFA + BiRoAD"),
        ("3DFA", "3DFA + BiRoAD (late)"),
        ("π0 (x)", "π0 (x) + BiRoAD"),
    ]
    res = _results(5)
    for rec in _results(0).records:
        if rec.method == "A":
            res.add(
                "A + B", rec.composition, rec.task, rec.role_config, train_seed=rec.train_seed, episodes=rec.episodes
            )
    diffs = paired_against_bases(res)
    assert [(d.a, d.b, d.composition) for d in diffs] == [("A", "A + B", "95_5")]
    assert all(v == 0 for v in diffs[0].diff.values())  # "A + B" played A's episodes exactly
