import io
import sys

from biroad._progress import progress_bar


def test_progress_bar_is_quiet_in_logs(monkeypatch):
    log = io.StringIO()  # not a terminal
    monkeypatch.setattr(sys, "stderr", log)
    bar = progress_bar(total=1000, desc="x", file=log)
    for _ in range(1000):
        bar.update(1)
    bar.close()
    assert bar.mininterval == 30.0
    assert log.getvalue().count("\r") <= 3  # the first and the final redraw, not one per step
    assert "1000/1000" in log.getvalue()
