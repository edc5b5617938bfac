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
