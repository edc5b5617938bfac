"""Pretrained checkpoints shipped with biroad: a manifest and one checkpoint folder per model, loaded offline.

``src/biroad/pretrained/manifest.json`` names each model with what made it (experiment, pool, commit, steps, seed),
its validation figures, its full-run evaluation numbers and the sha256 of every file; the folder beside it
(``<name>/policy.json``, ``model.safetensors``, the trainer's ``meta.json``) is an ordinary checkpoint.
``load_pretrained(name)`` checks the hashes and loads the weights strictly; every command that takes a checkpoint
takes ``pretrained:NAME`` (``biroad eval pretrained:3dfa-biroad-95_5``). Nothing is downloaded. ``write_pretrained``
(used by ``scripts/ship_pretrained.py``) copies a trained run's best checkpoint in and records it.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

from biroad.policies.base import Policy

__all__ = [
    "PREFIX",
    "PretrainedError",
    "list_pretrained",
    "load_pretrained",
    "pretrained_dir",
    "pretrained_entry",
    "resolve_pretrained",
    "write_pretrained",
]

PREFIX = "pretrained:"
MANIFEST = "manifest.json"
META = "meta.json"  # written by the trainer beside the weights


class PretrainedError(ValueError):
    """An unknown or damaged shipped checkpoint; the message says which and what to do."""


def pretrained_dir() -> Path:
    """Where the shipped checkpoints live (``BIROAD_PRETRAINED_DIR`` overrides it, e.g. for a lab's own set)."""
    return Path(os.environ.get("BIROAD_PRETRAINED_DIR") or Path(__file__).resolve().parents[1] / "pretrained")


def _manifest(root: Path | None = None) -> dict[str, Any]:
    path = (root or pretrained_dir()) / MANIFEST
    if not path.is_file():
        return {"models": {}}
    return json.loads(path.read_text())


def list_pretrained() -> list[str]:
    """The names of the shipped checkpoints."""
    return sorted(_manifest()["models"])


def pretrained_entry(name: str) -> dict[str, Any]:
    """The manifest's record of ``name`` (provenance, validation figures, full-run results, file hashes)."""
    models = _manifest()["models"]
    if name not in models:
        known = ", ".join(sorted(models)) or "none are shipped in this installation"
        raise PretrainedError(f"no pretrained checkpoint {name!r}; known: {known}")
    return dict(models[name])


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def resolve_pretrained(name: str) -> Path:
    """The checkpoint folder of ``name`` (``pretrained:`` prefix optional), after checking every file's sha256."""
    name = name.removeprefix(PREFIX)
    entry = pretrained_entry(name)
    folder = pretrained_dir() / name
    for file, digest in entry["sha256"].items():
        path = folder / file
        if not path.is_file():
            raise PretrainedError(f"pretrained {name!r}: {path} is missing; reinstall biroad")
        if _sha256(path) != digest:
            raise PretrainedError(
                f"pretrained {name!r}: {path} does not match its sha256 in the manifest (changed or damaged); "
                "reinstall biroad, or regenerate the set with scripts/ship_pretrained.py"
            )
    return folder


def load_pretrained(name: str, *, inference: dict[str, Any] | None = None, map_location: str = "cpu") -> Policy:
    """A shipped checkpoint, loaded strictly and offline (``list_pretrained()`` names them)."""
    from biroad.policies.checkpoint import load_policy

    return load_policy(resolve_pretrained(name), inference=inference, map_location=map_location)


def write_pretrained(checkpoint: str | Path, name: str, record: dict[str, Any], root: str | Path | None = None) -> Path:
    """Copy ``checkpoint`` (a checkpoint or run folder; its best) into the shipped set as ``name`` and record it
    in the manifest with ``record`` (provenance and figures) and the files' hashes. Only the weights that
    ``load_policy`` would use are kept (the EMA ones when saved), as ``model.safetensors``. An existing ``name``
    is refused: remove it from the manifest first to replace it."""
    from biroad.policies.checkpoint import EMA_WEIGHTS, POLICY_FILE, WEIGHTS, resolve_checkpoint

    root = Path(root) if root is not None else pretrained_dir()
    manifest = _manifest(root)
    if name in manifest["models"] or (root / name).exists():
        raise FileExistsError(f"pretrained {name!r} already exists under {root}; remove it first to replace it")
    src = resolve_checkpoint(checkpoint)
    weights = src / (EMA_WEIGHTS if (src / EMA_WEIGHTS).is_file() else WEIGHTS)
    folder = root / name
    folder.mkdir(parents=True)
    files = [POLICY_FILE, WEIGHTS]
    shutil.copyfile(src / POLICY_FILE, folder / POLICY_FILE)
    shutil.copyfile(weights, folder / WEIGHTS)
    if (src / META).is_file():  # the training's step, method, composition, seed and tasks (what evaluation reads)
        meta = json.loads((src / META).read_text())
        train = meta.setdefault("train_config", {})
        run_config = src.parent.parent / "config.json"  # the run's: its tasks, when training took the store's
        if not train.get("tasks") and run_config.is_file():
            per_task = json.loads(run_config.read_text()).get("dataset", {}).get("per_task", {})
            train["tasks"] = list(dict.fromkeys(k.split("/")[0] for k in per_task)) or None
        (folder / META).write_text(json.dumps(meta, indent=1))
        files.append(META)
    entry = dict(record)
    entry["sha256"] = {f: _sha256(folder / f) for f in files}
    manifest["models"][name] = entry
    manifest["models"] = dict(sorted(manifest["models"].items()))
    (root / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
    return folder
