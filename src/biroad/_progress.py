"""Progress bars: live on a terminal, a line every half minute when the output goes to a log file."""

from __future__ import annotations

import sys


def progress_bar(**kwargs):
    """A ``tqdm`` bar; when stderr is not a terminal it redraws at most every 30 s, so logs stay readable."""
    from tqdm import tqdm

    if not sys.stderr.isatty():
        kwargs.setdefault("mininterval", 30.0)
        kwargs.setdefault("ascii", True)
    kwargs.setdefault("dynamic_ncols", True)
    return tqdm(**kwargs)
