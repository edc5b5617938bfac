"""The claims page: verdicts follow the paired intervals, missing files leave claims "not measured"."""

from __future__ import annotations

import json

import numpy as np
import pytest

from biroad.cli.main import main
from biroad.eval.claims import CLAIMS, ClaimLabels, claims_page, evaluate_claims
from biroad.eval.paired import contrast, paired_difference
from biroad.eval.results import Results

L = ClaimLabels()
TASKS = ("handover", "lift_laptop", "pick_up_plate")


def _add(res: Results, method: str, comp: str, rates: dict[str, float], seeds=(0, 1), n: int = 40) -> None:
    """``method`` at ``comp`` with these success rates per configuration: the first ``rate·n`` episodes succeed,
    so a method with a higher rate wins every episode the lower one wins (a consistent, resolvable gain)."""
    for s in seeds:
        for task in TASKS:
            for cfg, rate in rates.items():
                k = round(rate * n)
                episodes = [{"seed": 900 + i, "success": i < k} for i in range(n)]
                res.add(method, comp, task, cfg, train_seed=s, episodes=episodes)


def _main(gain_50: float, gain_95: float, method_a: str = L.flow, method_b: str = L.flow_biroad) -> Results:
    res = Results()
    for comp, gain in (("50_50", gain_50), ("95_5", gain_95)):
        _add(res, method_a, comp, {"base": 0.6, "reversed": 0.3})
        _add(res, method_b, comp, {"base": 0.6 + gain, "reversed": 0.3 + gain})
    return res


def _verdicts(**kwargs) -> dict[int, str]:
    return {v.number: v.verdict for v in evaluate_claims(**kwargs)}


def test_a_difference_of_differences_is_the_two_paired_differences_apart():
    res = _main(0.1, 0.25)
    d50 = paired_difference(res, L.flow, L.flow_biroad, "50_50")
    d95 = paired_difference(res, L.flow, L.flow_biroad, "95_5")
    did = contrast(
        res,
        ((1, L.flow_biroad, "95_5"), (-1, L.flow, "95_5"), (-1, L.flow_biroad, "50_50"), (1, L.flow, "50_50")),
    )
    for k in ("base", "rev", "mean", "hm", "worst"):
        assert did.value[k] == pytest.approx(d95.diff[k] - d50.diff[k])
    assert did.ci["mean"].low > 0  # every resample keeps the 95:5 gain larger
    assert (did.n_seeds, did.n_episodes) == (2, 240)


def test_gains_at_both_compositions_larger_at_95_5_confirm_claims_1_and_2():
    v = _verdicts(main_flow=_main(0.1, 0.25), main_pi0=_main(0.1, 0.25, L.pi0, L.pi0_biroad))
    assert v[1] == "confirmed" and v[2] == "confirmed"
    assert v[3] == v[4] == v[5] == v[6] == "not measured"


def test_a_loss_at_95_5_does_not_confirm_and_no_difference_is_inconclusive():
    v = _verdicts(main_flow=_main(0.1, -0.1))
    assert v[1] == "not confirmed" and v[2] == "not confirmed"
    same = _verdicts(main_flow=_main(0.0, 0.0))
    assert same[1] == "inconclusive" and same[2] == "inconclusive"  # intervals [0, 0] hold 0


def test_both_backbones_are_read_and_a_missing_one_is_named():
    flow = _main(0.1, 0.25)
    pi0 = _main(0.1, -0.1, L.pi0, L.pi0_biroad)
    verdicts = evaluate_claims(main_flow=flow, main_pi0=pi0)
    assert verdicts[0].verdict == "not confirmed"  # π0's loss at 95:5 contradicts claim 1
    assert any(L.pi0_biroad in f.label for f in verdicts[0].findings)
    alone = evaluate_claims(main_flow=flow)[0]
    # every finding measured supports it, but π0's half is not measured: not yet confirmed
    assert alone.verdict == "inconclusive" and any("main-pi0" in m for m in alone.missing)
    assert alone.deciding is min(alone.findings, key=lambda f: f.ci.low)  # the weakest supporting finding
    only_50 = Results()
    _add(only_50, L.flow, "50_50", {"base": 0.6, "reversed": 0.3})
    _add(only_50, L.flow_biroad, "50_50", {"base": 0.7, "reversed": 0.4})
    one, two = evaluate_claims(main_flow=only_50)[:2]
    assert one.verdict == "inconclusive" and len(one.findings) == 3  # 50:50 measured, 95:5 named as missing
    assert two.verdict == "not measured" and any("lacks" in m and "95:5" in m for m in two.missing)


def _ablations(late_rev: float) -> Results:
    res = Results()
    _add(res, L.flow, "95_5", {"base": 0.7, "reversed": 0.2})
    for key in ("direct", "early", "middle", "middle+late"):
        _add(res, L.placements[key], "95_5", {"base": 0.7, "reversed": 0.25})
    _add(res, L.placements["late"], "95_5", {"base": 0.7, "reversed": late_rev})
    _add(res, L.param_matched_mlp, "95_5", {"base": 0.75, "reversed": 0.25})
    _add(res, L.flow_biroad, "95_5", {"base": 0.8, "reversed": 0.45})
    return res


def test_the_ablation_claims_read_the_placements_and_the_mlp():
    v = _verdicts(ablations=_ablations(late_rev=0.35))
    assert v[3] == "confirmed" and v[4] == "confirmed"
    worse_late = evaluate_claims(ablations=_ablations(late_rev=0.1))[2]
    assert worse_late.verdict == "not confirmed"
    assert L.placements["late"] in worse_late.deciding.label and "Rev." in worse_late.deciding.label


def test_an_ablation_part_decides_claim_4_and_leaves_claim_3_open():
    part = Results()  # one of the table's rows trained so far: the MLP, beside the plain actor and full
    _add(part, L.flow, "95_5", {"base": 0.7, "reversed": 0.2})
    _add(part, L.param_matched_mlp, "95_5", {"base": 0.75, "reversed": 0.25})
    _add(part, L.flow_biroad, "95_5", {"base": 0.8, "reversed": 0.45})
    three, four = evaluate_claims(ablations=part)[2:4]
    assert four.verdict == "confirmed" and not four.missing
    assert three.verdict == "inconclusive" and len(three.findings) == 1  # full − MLP on Mean, the rest to measure
    assert sum(L.placements["late"] in m for m in three.missing) == 3  # late − early, late − middle, full − late
    loses = Results()
    for method, rev in ((L.param_matched_mlp, 0.25), (L.flow_biroad, 0.05)):
        _add(loses, method, "95_5", {"base": 0.7, "reversed": rev})
    assert evaluate_claims(ablations=loses)[2].verdict == "not confirmed"  # a contradiction needs no other row


def test_the_data_baselines_claim_and_a_file_that_lacks_a_method():
    res = Results()
    _add(res, L.arm_swap, "95_5", {"base": 0.5, "reversed": 0.2})
    _add(res, L.oversampling, "95_5", {"base": 0.7, "reversed": 0.3})
    _add(res, L.flow_biroad, "95_5", {"base": 0.8, "reversed": 0.4})
    assert _verdicts(data_baselines=res)[5] == "confirmed"
    partial = Results()
    _add(partial, L.arm_swap, "95_5", {"base": 0.5, "reversed": 0.2})
    _add(partial, L.flow_biroad, "95_5", {"base": 0.8, "reversed": 0.4})
    claim5 = evaluate_claims(data_baselines=partial)[4]
    assert claim5.verdict == "inconclusive" and any(L.oversampling in m for m in claim5.missing)
    page = claims_page(evaluate_claims(data_baselines=partial))
    assert "| 5 | " + CLAIMS[5] + " | **inconclusive** (part not measured) |" in page


def _branch(antisym: list[float]) -> dict:
    tasks = ("handover", "lift_laptop", "pick_up_plate", "sweep_to_dustpan")
    probes = {t: {"symmetric": 0.5, "antisymmetric": a} for t, a in zip(tasks, antisym, strict=True)}
    return {"method": L.flow_biroad, "composition": "95_5", "probes": probes}


def test_the_branch_claim_tests_the_antisymmetric_probe_against_chance(tmp_path):
    path = tmp_path / "branches.json"
    path.write_text(json.dumps([_branch([0.95, 0.99, 0.9, 1.0])]))
    claim6 = evaluate_claims(branches=[path])[5]
    assert claim6.verdict == "confirmed" and "by construction" in claim6.note
    assert claim6.findings[0].value == pytest.approx(46.0)
    assert evaluate_claims(branches=[_branch([0.4, 0.6, 0.5, 0.45])])[5].verdict == "inconclusive"
    with_control = _branch([0.95, 0.99, 0.9, 1.0])
    for v in with_control["probes"].values():
        v["difference"] = 0.9
    assert "input difference (f_L − f_R)/2" in evaluate_claims(branches=[with_control])[5].note
    assert "90.0%" in evaluate_claims(branches=[with_control])[5].note
    seed1 = evaluate_claims(branches=[with_control, {**with_control, "train_seed": 1}])[5]  # two seeds' models
    assert [f.label.split(": ")[0] for f in seed1.findings] == [
        f"{L.flow_biroad} at 95:5",
        f"{L.flow_biroad} at 95:5, training seed 1",
    ]
    other = tmp_path / "other.json"
    other.write_text(json.dumps(_branch([0.9, 0.9, 0.9, 0.9])))
    both = evaluate_claims(branches=[path, other])
    page = claims_page(both, links={"branches": ["a/branches.json", "a/other.json"]})
    rows = [
        line for line in page.splitlines() if "antisymmetric probe accuracy − 50%" in line and "| supports |" in line
    ]
    assert len(rows) == 2 and "other.json" not in rows[0] and "other.json" in rows[1]  # each links its own file
    (tmp_path / "bad.json").write_text(json.dumps({"rows": 3}))
    with pytest.raises(ValueError, match="not a branch analysis"):
        evaluate_claims(branches=[tmp_path / "bad.json"])


def test_the_labels_are_the_benchs():
    from biroad.bench import EXPERIMENTS, _label

    def labels(name):
        return [_label(m, EXPERIMENTS[name].preset) for m in EXPERIMENTS[name].methods]

    assert labels("main-flow") == [L.flow, L.flow_biroad]
    assert labels("main-pi0") == [L.pi0, L.pi0_biroad]
    assert set(labels("ablations")) == {L.flow, L.flow_biroad, L.param_matched_mlp, *L.placements.values()}
    assert {L.arm_swap, L.oversampling, L.flow, L.flow_biroad} <= set(labels("data-baselines"))


def test_the_page_and_the_command(tmp_path, capsys):
    flow = tmp_path / "results" / "main_flow.json"
    flow.parent.mkdir()
    _main(0.1, 0.25).save(flow)
    page = claims_page(evaluate_claims(main_flow=flow), links={"main-flow": ["results/main_flow.json"]})
    # π0's half of claims 1 and 2 not given: every finding measured supports them, still inconclusive
    assert page.count("| **not measured** |") == 4 and page.count("| **inconclusive** (part not measured) |") == 2
    assert "[main_flow.json](results/main_flow.json)" in page
    for text in CLAIMS.values():
        assert text in page
    out = tmp_path / "docs" / "claims.md"
    out.parent.mkdir()
    assert main(["claims", "--main-flow", str(flow), "--out", str(out)]) == 0
    written = out.read_text()
    assert "](../results/main_flow.json)" in written and "Written by `biroad claims --main-flow" in written
    assert "1. " + CLAIMS[1] + ": inconclusive" in capsys.readouterr().out
    assert main(["claims", "--main-flow", str(flow), "--out", str(out)]) == 2  # never over a page
    assert "--overwrite" in capsys.readouterr().err
    assert main(["claims"]) == 2
    assert "give at least one results file" in capsys.readouterr().err


def test_an_experiments_parts_read_as_one(tmp_path, capsys):
    """``--main-flow A B``: the parts' files of one experiment (e.g. a composition's second seed written as a part)
    decide as the whole's file does; a record two files both hold is taken once where it is the same record (a run
    two parts share) and refused, naming both files, where it differs."""
    whole = _main(0.1, 0.25)
    paths = []
    for comp in whole.compositions():
        part = Results([r for r in whole.records if r.composition == comp])
        paths.append(part.save(tmp_path / f"part_{comp}.json"))
    whole.save(tmp_path / "whole.json")
    a, b = evaluate_claims(main_flow=whole), evaluate_claims(main_flow=Results.load_all(paths))
    assert [(f.value, f.ci) for v in a for f in v.findings] == [(f.value, f.ci) for v in b for f in v.findings]
    assert main(["claims", "--main-flow", *map(str, paths)]) == 0
    page = capsys.readouterr().out
    assert "[part_50_50.json](" in page and "[part_95_5.json](" in page
    assert page.count("| **inconclusive** (part not measured) |") == 2
    assert main(["report", *map(str, paths)]) == 0
    from_parts = capsys.readouterr().out
    assert main(["report", str(tmp_path / "whole.json")]) == 0
    assert capsys.readouterr().out == from_parts  # the two parts render as the whole
    # a composition with a second training seed beside the other's first: each finding says on how many it stands
    Results([r for r in whole.records if r.composition == "50_50" and r.train_seed == 0]).save(tmp_path / "s0.json")
    assert main(["claims", "--main-flow", str(tmp_path / "s0.json"), str(paths[1])]) == 0
    page = capsys.readouterr().out
    rows = [line.split(" | ")[2] for line in page.splitlines() if line.startswith("| (3DFA + BiRoAD)")]
    assert rows and set(rows) == {"1", "2"}
    assert "The findings with 1 under Seeds (from `main-flow`) stand on one training seed" in page
    assert main(["claims", "--main-flow", str(paths[0]), str(tmp_path / "whole.json")]) == 0  # shared: taken once
    c = evaluate_claims(main_flow=Results.load_all([paths[0], tmp_path / "whole.json"]))
    assert [(f.value, f.ci) for v in a for f in v.findings] == [(f.value, f.ci) for v in c for f in v.findings]
    capsys.readouterr()
    other = json.loads((tmp_path / "whole.json").read_text())
    other["records"][0]["meta"] = {"checkpoint": "another run"}
    (tmp_path / "other.json").write_text(json.dumps(other))
    assert main(["claims", "--main-flow", str(paths[0]), str(tmp_path / "other.json")]) == 2
    err = capsys.readouterr().err
    assert "both hold" in err and str(paths[0]) in err and "other.json" in err


def test_a_seed_of_a_file_is_read_beside_another_files_other_seed(tmp_path, capsys):
    """``FILE@SEEDS``: seed 0 of a two-seed file beside a file whose seed 1 was trained again (another pool) decides
    as the two seeds do, where the two whole files are refused (both hold seed 1); the page links the file and
    says which seed it read."""
    whole = _main(0.1, 0.25)
    whole.save(tmp_path / "two_seeds.json")
    again = Results([r for r in whole.records if r.train_seed == 1])
    for rec in again.records:
        rec.meta["bench"] = {"pool": {"train": "f" * 64}}  # seed 1 again, on another pool
    again.save(tmp_path / "seed1.json")
    picked = Results.load(f"{tmp_path / 'two_seeds.json'}@0")
    assert {r.train_seed for r in picked.records} == {0} and picked.methods() == whole.methods()
    assert len(picked) == len(whole) // 2
    both = Results.load_all([f"{tmp_path / 'two_seeds.json'}@0", tmp_path / "seed1.json"])
    a, b = evaluate_claims(main_flow=whole), evaluate_claims(main_flow=both)
    assert [(f.value, f.ci) for v in a for f in v.findings] == [(f.value, f.ci) for v in b for f in v.findings]
    out = tmp_path / "docs" / "claims.md"
    out.parent.mkdir()
    args = ["claims", "--main-flow", f"{tmp_path / 'two_seeds.json'}@0", str(tmp_path / "seed1.json"), "--out"]
    assert main([*args, str(out)]) == 0
    page = out.read_text()
    assert "[two_seeds.json, seed 0](../two_seeds.json)" in page and "[seed1.json](../seed1.json)" in page
    assert "two_seeds.json@0" in page.splitlines()[2]  # the command as given
    capsys.readouterr()
    assert main(["claims", "--main-flow", str(tmp_path / "two_seeds.json"), str(tmp_path / "seed1.json")]) == 2
    assert "both hold" in capsys.readouterr().err
    assert main(["report", f"{tmp_path / 'two_seeds.json'}@0,1", "--no-ci"]) == 0  # both seeds: the whole file
    assert main(["report", str(tmp_path / "two_seeds.json"), "--no-ci"]) == 0
    outs = capsys.readouterr().out
    assert outs[: len(outs) // 2] == outs[len(outs) // 2 :]
    assert main(["report", f"{tmp_path / 'two_seeds.json'}@3"]) == 2
    assert "holds no records of training seed 3 (its seeds: 0, 1)" in capsys.readouterr().err
    assert main(["report", f"{tmp_path / 'missing.json'}@0"]) == 2
    assert "no results file at " + str(tmp_path / "missing.json") in capsys.readouterr().err


def test_claims_reject_a_file_that_is_not_results(tmp_path, capsys):
    bad = tmp_path / "x.json"
    bad.write_text(json.dumps({"format": "other"}))
    assert main(["claims", "--main-flow", str(bad)]) == 2
    assert "not a biroad results file" in capsys.readouterr().err


def test_verdicts_are_deterministic():
    a = evaluate_claims(main_flow=_main(0.05, 0.1))
    b = evaluate_claims(main_flow=_main(0.05, 0.1))
    assert [(f.value, f.ci) for v in a for f in v.findings] == [(f.value, f.ci) for v in b for f in v.findings]
    assert np.isfinite([f.value for f in a[0].findings]).all()


def test_provenance_names_the_pool_and_each_runs_code_resumes_included():
    from biroad.eval.claims import provenance

    res = Results()
    a, b = "a" * 40, "b" * 40
    for method, trained in ((L.flow, a), (L.flow_biroad, f"{a}, resumed at step 1000 on {b}")):
        res.add(method, "50_50", "handover", "base", outcomes=[True], train_seed=0,
                meta={"bench": {"pool": {"train": "c" * 64}, "trained_commit": trained}})  # fmt: skip
    text = provenance(res)
    assert f"training pool {'c' * 12};" in text  # where it was collected: not recorded in these records
    res.add(L.flow, "95_5", "handover", "base", outcomes=[True], train_seed=0,
            meta={"bench": {"pool": {"train": "d" * 64}, "trained_commit": b,
                            "platform": {"pool": [{"simd": "AVX512_SKX"}], "evaluation": None}}})  # fmt: skip
    assert f"training pool {'c' * 12}, {'d' * 12} (AVX512_SKX);" in provenance(res)
    assert f"trained at {'a' * 12}, {'a' * 12}, resumed at step 1000 on {'b' * 12}" in text
