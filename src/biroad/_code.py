"""Which code this is: the package's version and, in a git checkout, its commit (runs and results record it); and
which machine runs it (``platform_info``: a pool or an evaluation is deterministic on one platform only).

The commit is read when this module is first imported, so a long-running process (a training) records the code it
imported, not a later state of the checkout."""

from __future__ import annotations

import functools
import platform
import subprocess
import sys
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


# numpy's SIMD dispatch levels, best first: the sine, cosine and exponential kernels (and so the experts' and the
# simulator's floating point) differ between them in the last bits, and episodes diverge from there
_SIMD_LEVELS = ("AVX512_SKX", "AVX512F", "AVX2", "SSE42", "SVE", "ASIMD", "NEON", "VSX")


def platform_info(*, with_torch: bool = True) -> dict[str, str | None]:
    """What a simulation's or a model's arithmetic depends on besides the code: the CPU architecture and model, the
    SIMD level numpy dispatches to, the versions of Python, numpy and MuJoCo, and (``with_torch``), where this
    process has imported torch, its version and CPU capability. The same seed gives the same episode, pool and
    result on one platform; a pool collected again on another (an AVX-512 machine after an AVX2 one, say) can
    differ, and its digest says so. Imports nothing heavy that the process has not imported (the simulator's
    processes have no torch)."""
    info = dict(_platform_base())
    torch = sys.modules.get("torch") if with_torch else None
    if torch is not None:
        info["torch"] = torch.__version__
        info["torch_cpu_capability"] = torch.backends.cpu.get_cpu_capability()
    return info


@functools.cache
def _platform_base() -> dict[str, str | None]:
    import numpy as np

    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__ as features
    info: dict[str, str | None] = {
        "machine": platform.machine(),
        "cpu": _cpu_model(),
        "simd": next((level for level in _SIMD_LEVELS if features.get(level)), None),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    try:
        import mujoco

        info["mujoco"] = mujoco.__version__
    except ImportError:
        info["mujoco"] = None
    return info


def _cpu_model(cpuinfo: str | None = None) -> str | None:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else ``platform.processor()``): libraries such as MKL take
    other code paths on another vendor's CPU at the same instruction set. With the family and model numbers where
    the file gives them (``AMD EPYC (family 26, model 2)``): a virtual machine's name is often the vendor's line
    alone, and two machines under one name can round differently (two AMD EPYC AVX-512 machines, one of family 26,
    the other's not recorded, gave the same trained weights and other last digits of a distance in the simulator:
    measured)."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return platform.processor() or None
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        if not key.strip():  # a blank line ends the first CPU's block: every core's is the same
            if fields:
                break
            continue
        fields.setdefault(key.strip(), value.strip())
    name = fields.get("model name") or None
    if name is None:
        return platform.processor() or None
    family, model = fields.get("cpu family"), fields.get("model")
    return f"{name} (family {family}, model {model})" if family and model else name


def note_platform(platforms: list | None, *, with_torch: bool = True) -> list[dict[str, str | None]]:
    """``platforms`` (the distinct platforms that wrote into a pool or an evaluation folder, in order) with this
    process's ``platform_info`` added where it is not the last (a pool's, of simulation alone: ``with_torch=False``,
    so that a process that happens to have imported torch does not read as another machine)."""
    platforms = list(platforms or [])
    here = platform_info(with_torch=with_torch)
    return platforms if platforms[-1:] == [here] else [*platforms, here]


code_commit()  # at import: the code this process runs
