"""Which code this is: the package's version and, in a git checkout, its commit (runs and results record it).

The commit is read when this module is first imported, so a long-running process (a training) records the code it
imported, not a later state of the checkout."""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path


@functools.cache
def code_commit() -> str | None:
    """The git commit of this package's source, ``+dirty`` with uncommitted changes under it; None outside a
    checkout of this project (an installed wheel, even inside someone else's repository) or without git."""
    here = Path(__file__).resolve().parent
    if here.parent.name != "src" or not (here.parent.parent / "pyproject.toml").is_file():
        return None  # not the project's src/biroad: a git repository around it would be another project's

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(here), *args], capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()

    try:
        head = git("rev-parse", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no", "--", ".")
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "") if head else None


def code_version() -> dict[str, str | None]:
    """``{"biroad_version": ..., "commit": ...}``: what a run folder's config.json and a bench record keep."""
    from biroad import __version__

    return {"biroad_version": __version__, "commit": code_commit()}


code_commit()  # at import: the code this process runs
