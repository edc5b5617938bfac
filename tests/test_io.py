import os
import stat

import pytest

from biroad._io import atomic_write_text, default_mode


def test_atomic_write_gives_the_umask_mode_and_never_overwrites_when_asked(tmp_path):
    old = os.umask(0o022)
    try:
        path = atomic_write_text(tmp_path / "a" / "out.json", "{}\n")
        assert stat.S_IMODE(path.stat().st_mode) == 0o644 == default_mode()
        assert default_mode(directory=True) == 0o755
    finally:
        os.umask(old)
    assert path.read_text() == "{}\n"
    with pytest.raises(FileExistsError, match="overwritten"):
        atomic_write_text(path, "other", overwrite=False)
    assert path.read_text() == "{}\n"
    assert [p.name for p in path.parent.iterdir()] == ["out.json"]  # no temporary file left
