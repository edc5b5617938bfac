"""The diagnostic scripts under scripts/ run and say what they promise."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from biroad.data import store_path

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def test_one_batch_fits_the_batch_it_sees_again_and_again(tiny_store):
    out = subprocess.run(
        [
            sys.executable,
            str(SCRIPTS / "one_batch.py"),
            "--data",
            str(store_path(tiny_store, "train")),
            "--preset",
            "debug",
            "--composition",
            "3_3",
            "--steps",
            "40",
            "--every",
            "20",
            "--set",
            'biroad="biroad"',
        ],
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    ).stdout
    rows = [json.loads(line) for line in out.splitlines()]
    assert [r["step"] for r in rows] == [1, 20, 40]
    assert rows[-1]["loss"] < rows[0]["loss"]  # the same batch: the loss falls


def test_swap_follow_compares_each_slot_with_both_arms_targets(tiny_run, tiny_store, tmp_path):
    sys.path.insert(0, str(SCRIPTS))
    try:
        import swap_follow
    finally:
        sys.path.remove(str(SCRIPTS))
    store = str(store_path(tiny_store, "train"))
    result = swap_follow.follow(str(tiny_run), store)
    per = result["families"]["handover"]
    from biroad.data import open_dataset

    rows = open_dataset(store).num_rows
    assert set(per) == {"as is", "swapped"} and per["as is"]["slots"] == per["swapped"]["slots"] == 2 * rows
    for r in per.values():
        assert r["nearer_own"] + r["nearer_other"] == 1.0 and 0.0 <= r["near_neither"] <= 1.0
    assert result == swap_follow.follow(str(tiny_run), store)  # seeded: the same numbers again
    assert "| handover | swapped |" in swap_follow.table(result)
    out = tmp_path / "f.json"
    cmd = [sys.executable, str(SCRIPTS / "swap_follow.py"), str(tiny_run), "--data", store, "--out", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=600)
    assert json.loads(out.read_text())["families"]["handover"]["swapped"] == per["swapped"]
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode != 0 and "exists" in again.stderr  # never over a file
