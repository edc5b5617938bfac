"""The README's Python examples run as written and print what the README says they print."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
# a Python block, and the text block right after it if there is one: what the block prints
EXAMPLE = re.compile(r"```python\n(.*?)```\n(?:\n```text\n(.*?)```\n)?", flags=re.S)
# every Python block runs, except those that say they need data collected first
EXAMPLES = [
    (code, shown)
    for code, shown in EXAMPLE.findall(README.read_text(encoding="utf-8"))
    if not code.startswith("# needs ")
]


def _lines(text: str) -> list[str]:
    return [line.rstrip() for line in text.strip("\n").splitlines()]


def test_readme_has_examples_and_shows_their_output():
    assert len(EXAMPLES) >= 3 and sum(bool(shown) for _, shown in EXAMPLES) >= 3


@pytest.mark.parametrize("index", range(len(EXAMPLES)))
def test_readme_example_prints_what_the_readme_shows(index, tmp_path, monkeypatch, capsys):
    code, shown = EXAMPLES[index]
    monkeypatch.chdir(tmp_path)  # examples that write files write them here
    exec(compile(code, f"README.md example {index}", "exec"), {"__name__": "__readme__"})
    printed = capsys.readouterr().out
    assert _lines(printed) == _lines(shown), "the README shows other output than the example prints"
