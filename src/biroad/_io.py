"""Small file helpers: atomic writes, so an interrupted run never leaves a half-written file."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def default_mode(*, directory: bool = False) -> int:
    """The permissions a plain ``open`` or ``mkdir`` would give under the current umask.

    ``tempfile.mkstemp`` and ``mkdtemp`` create private (0600 / 0700) entries; files renamed into place
    from them get these modes instead, so results and checkpoints stay readable as users expect.
    """
    mask = None
    try:  # Linux: read it without changing it (setting it briefly would race other threads' file creation)
        with open("/proc/self/status") as f:
            mask = next((int(line.split()[1], 8) for line in f if line.startswith("Umask:")), None)
    except OSError:
        pass
    if mask is None:
        mask = os.umask(0o022)
        os.umask(mask)
    return (0o777 if directory else 0o666) & ~mask


def atomic_write_text(path: str | os.PathLike[str], text: str, *, overwrite: bool = True) -> Path:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename.

    With ``overwrite=False`` an existing file is never replaced (``FileExistsError``).
    """
    path = Path(path)
    if not overwrite and path.exists():
        raise FileExistsError(f"{path} exists and would be overwritten; choose another path or pass overwrite=True")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, default_mode())
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        if not overwrite and path.exists():  # appeared while we were writing
            raise FileExistsError(f"{path} appeared while writing; refusing to overwrite it")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
