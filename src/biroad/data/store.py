"""The demonstration store: one Zarr (v3) group per split, one row per keypose transition.

Layout of ``<split>.zarr/``::

    zarr.json                 group attributes: schema version, package version, settings, tasks,
                              instructions, roles, cameras
    rgb/         (N, ncam, 3, H, W)  uint8     the observation the keypose was chosen from
    depth/       (N, ncam, H, W)     float16   metres (z-depth); point clouds follow from K and E
    intrinsics/  (N, ncam, 3, 3)     float32
    extrinsics/  (N, ncam, 4, 4)     float32   camera-to-world, OpenCV axes
    proprio/     (N, nhist, 2, 8)    float32   end-effector history, oldest first (the first repeated)
    action/      (N, 1, 2, 8)        float32   the next keypose, rows (left, right)
    task_id/     (N,)                int16     index into the ``tasks`` attribute
    role_config/ (N,)                int8      0 base, 1 reversed
    episode/     (N,)                int32     index into the manifest's episode table
    step/        (N,)                int16     keypose index within the episode
    seed/        (N,)                int64     the episode's seed
    roles/       (N, 2)              int8      role index of the left and the right arm (analysis only)
    manifest/zarr.json        attributes: what is committed (the episode table, failed seeds, rows)

Beside it, ``<split>.zarr.digest.json`` keeps the store's content digest once computed (``store_digest``).

Rows beyond the manifest's row count are leftovers of an interrupted write and are ignored (and
overwritten when collection resumes). Every file is replaced atomically (Zarr's local store writes a
temporary file and renames it), and the manifest is written after an episode's rows, so a store is
always consistent with its manifest.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from biroad._code import note_platform

SCHEMA_VERSION = 1
MANIFEST = "manifest"  # child group whose attributes hold the manifest
STORE_FORMAT = "biroad-demos"
ROWS_PER_CHUNK = 16


@dataclass(frozen=True)
class StoreSettings:
    """What a store holds; a store is only ever appended to with the same settings."""

    split: str  # "train" or "val"
    tasks: tuple[str, ...]
    cameras: tuple[str, ...]
    image_size: int
    nhist: int  # proprioception history per row (3DFA: 3)
    perturb: float = 0.0  # m: the expert's recovery perturbations (``run_expert``); 0 = clean demonstrations
    experts: tuple[int, ...] = ()  # ``Task.expert_version`` of each task; () = 1 for every task
    push_scale: float = 0.0  # pushers displaced by this fraction of ``perturb`` (``run_expert``)

    # how the expert was displaced while recording (the training split only): the splits of one pool differ here
    RECOVERY = ("perturb", "push_scale")

    def __post_init__(self) -> None:
        if not self.experts:
            object.__setattr__(self, "experts", (1,) * len(self.tasks))
        elif len(self.experts) != len(self.tasks):
            raise ValueError(f"experts: one version per task expected ({len(self.tasks)}), got {self.experts}")

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["tasks"], d["cameras"] = list(self.tasks), list(self.cameras)
        d["experts"] = dict(zip(self.tasks, self.experts, strict=True))
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> StoreSettings:
        return cls(
            split=str(d["split"]),
            tasks=tuple(d["tasks"]),
            cameras=tuple(d["cameras"]),
            image_size=int(d["image_size"]),
            nhist=int(d["nhist"]),
            perturb=float(d.get("perturb", 0.0)),  # stores written before the field are clean
            # stores written before the field hold every task's first expert
            experts=tuple(int(d.get("experts", {}).get(t, 1)) for t in d["tasks"]),
            push_scale=float(d.get("push_scale", 0.0)),
        )

    def differences(
        self, other: StoreSettings, ignore: tuple[str, ...] = (), other_name: str = "asked for"
    ) -> list[str]:
        """What differs from ``other``, one phrase per setting (the fields in ``ignore`` left out)."""
        a, b = self.to_json(), other.to_json()
        skip = {"experts", *ignore}
        out = [f"{k}: store has {a[k]!r}, {other_name} {b[k]!r}" for k in a if k not in skip and a[k] != b[k]]
        if a["tasks"] == b["tasks"] and "experts" not in ignore:
            out += [
                f"the {t} expert: store has version {v}, {other_name} version {b['experts'][t]} (the task has changed)"
                for t, v in a["experts"].items()
                if v != b["experts"][t]
            ]
        return out


def row_arrays(s: StoreSettings) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Per-row shape (without the row axis) and dtype of every array."""
    n, h = len(s.cameras), s.image_size
    return {
        "rgb": ((n, 3, h, h), np.dtype(np.uint8)),
        "depth": ((n, h, h), np.dtype(np.float16)),
        "intrinsics": ((n, 3, 3), np.dtype(np.float32)),
        "extrinsics": ((n, 4, 4), np.dtype(np.float32)),
        "proprio": ((s.nhist, 2, 8), np.dtype(np.float32)),
        "action": ((1, 2, 8), np.dtype(np.float32)),
        "task_id": ((), np.dtype(np.int16)),
        "role_config": ((), np.dtype(np.int8)),
        "episode": ((), np.dtype(np.int32)),
        "step": ((), np.dtype(np.int16)),
        "seed": ((), np.dtype(np.int64)),
        "roles": ((2,), np.dtype(np.int8)),
    }


FLOAT_ARRAYS = ("depth", "intrinsics", "extrinsics", "proprio", "action")


@dataclass
class Manifest:
    """What is committed. ``episodes[i] = (task_id, role_config, seed, row_start, n_rows)``."""

    rows: int = 0
    episodes: list[tuple[int, int, int, int, int]] = field(default_factory=list)
    failures: list[tuple[int, int, int, str]] = field(default_factory=list)  # (task_id, cfg, seed, reason)

    def to_json(self) -> dict[str, Any]:
        return {
            "rows": self.rows,
            "episodes": [list(e) for e in self.episodes],
            "failures": [list(f) for f in self.failures],
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Manifest:
        return cls(
            rows=int(d["rows"]),
            episodes=[tuple(int(v) for v in e) for e in d["episodes"]],  # type: ignore[misc]
            failures=[(int(f[0]), int(f[1]), int(f[2]), str(f[3])) for f in d["failures"]],
        )

    def episode_array(self) -> np.ndarray:
        """The episode table as an ``(E, 5)`` int64 array."""
        return np.array(self.episodes, dtype=np.int64).reshape(-1, 5)


class StoreError(ValueError):
    """A store that is missing, of another schema, or damaged; the message says what and where."""


def _zarr():
    import zarr

    return zarr


def _codec():
    from zarr.codecs import BloscCodec, BloscShuffle

    return BloscCodec(cname="zstd", clevel=3, shuffle=BloscShuffle.bitshuffle)


class DemoStore:
    """A demonstration store opened for reading (``open_dataset``) or appending (``create_or_open``)."""

    def __init__(self, path: Path, group: Any, settings: StoreSettings, manifest: Manifest, attrs: dict) -> None:
        self.path = path
        self.group = group
        self.settings = settings
        self.manifest = manifest
        self.attrs = attrs

    # -- creating and appending -------------------------------------------------------------------

    @classmethod
    def create_or_open(cls, path: str | Path, settings: StoreSettings, meta: Mapping[str, Any]) -> DemoStore:
        """Open ``path`` to append with ``settings``, or create it. A store with other settings or
        another schema version is refused with a message saying what differs."""
        path = Path(path)
        if (path / "zarr.json").exists():
            store = open_dataset(path, check_values=False)
            diff = store.settings.differences(settings)
            if diff:
                raise StoreError(
                    f"{path} was collected with other settings ({'; '.join(diff)}); collect into another "
                    "folder, or repeat the original settings to resume"
                )
            store.group = _zarr().open_group(str(path), mode="r+")
            return store
        if path.exists() and any(path.iterdir()):
            raise StoreError(f"{path} exists and is not a biroad store; refusing to write into it")
        zarr = _zarr()
        from biroad import __version__

        group = zarr.open_group(str(path), mode="w-")
        attrs = {
            "format": STORE_FORMAT,
            "schema_version": SCHEMA_VERSION,
            "biroad_version": __version__,
            "settings": settings.to_json(),
            "platforms": note_platform(None, with_torch=False),  # where it was collected (biroad._code.platform_info)
            **dict(meta),
        }
        group.attrs.update(attrs)
        for name, (shape, dtype) in row_arrays(settings).items():
            group.create_array(
                name,
                shape=(0, *shape),
                chunks=(ROWS_PER_CHUNK, *shape),
                dtype=dtype,
                compressors=[_codec()],
                fill_value=0,
            )
        group.create_group(MANIFEST)
        manifest = Manifest()
        store = cls(path, group, settings, manifest, attrs)
        store._commit()
        return store

    def _commit(self) -> None:
        self.group[MANIFEST].attrs.put(self.manifest.to_json())
        platforms = note_platform(self.attrs.get("platforms"), with_torch=False)
        if platforms != self.attrs.get("platforms"):  # collected into on another machine too: both are kept
            self.group.attrs["platforms"] = self.attrs["platforms"] = platforms

    def append_episode(self, rows: Mapping[str, np.ndarray], *, task_id: int, role_config: int, seed: int) -> None:
        """Write one episode's rows (arrays with a leading row axis) and commit it."""
        spec = row_arrays(self.settings)
        n = None
        for name, (shape, _) in spec.items():
            if name in ("episode",):
                continue
            arr = np.asarray(rows[name])
            if arr.shape[1:] != shape:
                raise StoreError(
                    f"episode seed {seed}: array {name!r} has rows of shape {arr.shape[1:]}, expected {shape}"
                )
            n = arr.shape[0] if n is None else n
            if arr.shape[0] != n:
                raise StoreError(f"episode seed {seed}: array {name!r} has {arr.shape[0]} rows, others {n}")
        assert n is not None and n > 0
        start = self.manifest.rows
        ep_index = len(self.manifest.episodes)
        # write every chunk, even one that equals the fill value, so a missing chunk means damage
        with _zarr().config.set({"array.write_empty_chunks": True}):
            for name, (shape, dtype) in spec.items():
                arr = self.group[name]
                if arr.shape[0] != start + n:
                    arr.resize((start + n, *shape))
                value = np.full(n, ep_index, dtype=dtype) if name == "episode" else np.asarray(rows[name], dtype=dtype)
                arr[start : start + n] = value
        self.manifest.rows = start + n
        self.manifest.episodes.append((task_id, role_config, seed, start, n))
        self._commit()

    def record_failure(self, *, task_id: int, role_config: int, seed: int, reason: str) -> None:
        self.manifest.failures.append((task_id, role_config, seed, reason))
        self._commit()

    # -- reading ----------------------------------------------------------------------------------

    @property
    def tasks(self) -> tuple[str, ...]:
        return self.settings.tasks

    @property
    def num_rows(self) -> int:
        return self.manifest.rows

    @property
    def num_episodes(self) -> int:
        return len(self.manifest.episodes)

    def episodes(self, task: str | None = None, role_config: int | None = None) -> np.ndarray:
        """Episode table rows ``(task_id, role_config, seed, row_start, n_rows)``, in commit order."""
        table = self.manifest.episode_array()
        keep = np.ones(len(table), dtype=bool)
        if task is not None:
            keep &= table[:, 0] == self.tasks.index(task)
        if role_config is not None:
            keep &= table[:, 1] == role_config
        return table[keep]

    def read(self, name: str, rows: np.ndarray | slice | None = None) -> np.ndarray:
        """Committed rows of array ``name`` (all of them, a slice, or an index array)."""
        arr = self.group[name]
        if rows is None:
            return np.asarray(arr[: self.num_rows])
        if isinstance(rows, slice):
            start, stop, step = rows.indices(self.num_rows)
            return np.asarray(arr[start:stop:step])
        return np.asarray(arr.get_orthogonal_selection((np.asarray(rows),)))

    def summary(self) -> dict[str, Any]:
        table = self.manifest.episode_array()
        out: dict[str, Any] = {
            "rows": self.num_rows,
            "episodes": self.num_episodes,
            "failures": len(self.manifest.failures),
        }
        for t, task in enumerate(self.tasks):
            for c, cfg in enumerate(("base", "reversed")):
                sel = (table[:, 0] == t) & (table[:, 1] == c)
                out[f"{task}/{cfg}"] = {"episodes": int(sel.sum()), "rows": int(table[sel, 4].sum())}
        return out


def open_dataset(path: str | Path, *, check_values: bool = True) -> DemoStore:
    """Open and validate a store: schema version, arrays, shapes, dtypes, counts and (with
    ``check_values``) finite values. A problem raises ``StoreError`` naming the array and episode."""
    path = Path(path)
    if not (path / "zarr.json").is_file():
        raise StoreError(f"no biroad store at {path} (no zarr.json); collect one with 'biroad collect'")
    zarr = _zarr()
    try:
        group = zarr.open_group(str(path), mode="r")
        attrs = dict(group.attrs)
    except Exception as e:  # a damaged zarr.json
        raise StoreError(f"{path}: cannot read the store's metadata ({e})") from e
    if attrs.get("format") != STORE_FORMAT:
        raise StoreError(f"{path}: not a biroad demonstration store (format={attrs.get('format')!r})")
    version = attrs.get("schema_version")
    if version != SCHEMA_VERSION:
        raise StoreError(
            f"{path}: store schema version {version!r} (written by biroad {attrs.get('biroad_version')}), "
            f"this biroad reads version {SCHEMA_VERSION}; collect the data again or use that release"
        )
    settings = StoreSettings.from_json(attrs["settings"])
    if not (path / MANIFEST / "zarr.json").is_file():
        raise StoreError(f"{path}: the manifest is missing; the store was never committed")
    try:
        manifest = Manifest.from_json(json.loads((path / MANIFEST / "zarr.json").read_text())["attributes"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, IndexError) as e:
        raise StoreError(f"{path}: the manifest ({MANIFEST}/zarr.json) is damaged ({e})") from e
    store = DemoStore(path, group, settings, manifest, attrs)
    _validate(store, check_values=check_values)
    return store


def _validate(store: DemoStore, *, check_values: bool) -> None:
    path, man = store.path, store.manifest
    table = man.episode_array()
    # the episode table covers the rows exactly, in order
    expect = 0
    for i, (t, c, seed, start, n) in enumerate(table):
        if start != expect or n <= 0:
            raise StoreError(f"{path}: episode {i} (seed {seed}) starts at row {start}, expected row {expect}")
        if not 0 <= t < len(store.tasks) or c not in (0, 1):
            raise StoreError(f"{path}: episode {i} (seed {seed}) has task id {t} / configuration {c}")
        expect += n
    if expect != man.rows:
        raise StoreError(f"{path}: the episode table covers {expect} rows, the manifest says {man.rows}")
    names = set(store.group.array_keys())
    for name, (shape, dtype) in row_arrays(store.settings).items():
        if name not in names:
            raise StoreError(f"{path}: array {name!r} is missing")
        arr = store.group[name]
        if tuple(arr.shape[1:]) != shape or arr.dtype != dtype:
            raise StoreError(
                f"{path}: array {name!r} has rows of shape {tuple(arr.shape[1:])} and dtype {arr.dtype}, "
                f"expected {shape} and {dtype}"
            )
        if arr.shape[0] < man.rows:
            raise StoreError(
                f"{path}: array {name!r} holds {arr.shape[0]} rows but {man.rows} are committed (truncated store)"
            )
    if man.rows == 0:
        return
    episode_of_row = np.repeat(np.arange(len(table)), table[:, 4])
    # every chunk that holds committed rows exists (Zarr reads a missing chunk as zeros, silently)
    n_chunks = -(-man.rows // ROWS_PER_CHUNK)
    for name, (shape, _) in row_arrays(store.settings).items():
        tail = "/0" * len(shape)
        for i in range(n_chunks):
            if not (path / name / "c" / f"{i}{tail}").is_file():
                row = i * ROWS_PER_CHUNK
                e = int(episode_of_row[row])
                raise StoreError(
                    f"{path}: array {name!r} lacks the chunk of rows {row}-{min(row + ROWS_PER_CHUNK, man.rows) - 1} "
                    f"(episode {e}, seed {table[e, 2]}); the store is damaged"
                )
    for name in ("episode", "step"):
        values = store.read(name)
        if name == "episode":
            bad = np.flatnonzero(values != episode_of_row)
        else:
            starts = np.repeat(table[:, 3], table[:, 4])
            bad = np.flatnonzero(values != np.arange(man.rows) - starts)
        if bad.size:
            e = int(episode_of_row[bad[0]])
            raise StoreError(f"{path}: array {name!r} is wrong at row {bad[0]} (episode {e}, seed {table[e, 2]})")
    if not check_values:
        return
    for name in row_arrays(store.settings):  # every chunk decodes; float arrays hold finite values
        arr = store.group[name]
        step = ROWS_PER_CHUNK * 64
        for start in range(0, man.rows, step):
            try:
                block = np.asarray(arr[start : min(start + step, man.rows)])
            except Exception as e:
                e_idx = int(episode_of_row[start])
                raise StoreError(
                    f"{path}: array {name!r} cannot be read near row {start} (episode {e_idx}, seed "
                    f"{table[e_idx, 2]}): {e}"
                ) from e
            if name not in FLOAT_ARRAYS:
                continue
            finite = np.isfinite(block.reshape(block.shape[0], -1)).all(axis=1)
            if not finite.all():
                row = start + int(np.flatnonzero(~finite)[0])
                e_idx = int(episode_of_row[row])
                raise StoreError(
                    f"{path}: array {name!r} holds a non-finite value at row {row} (episode {e_idx}, seed "
                    f"{table[e_idx, 2]}, step {row - table[e_idx, 3]})"
                )


def store_path(root: str | os.PathLike[str], split: str) -> Path:
    return Path(root) / f"{split}.zarr"


def check_tasks(tasks: Sequence[str]) -> None:
    if len(set(tasks)) != len(tasks):
        raise ValueError(f"tasks repeat: {list(tasks)}")


DIGEST_SUFFIX = ".digest.json"  # beside the store (<split>.zarr.digest.json): its digest and what it was computed for
_DIGEST_ROWS = 1024  # rows hashed at a time


def _manifest_key(store: DemoStore) -> str:
    """What the digest covers (settings and manifest), hashed, and what the files are now (their number, sizes and
    latest change): the kept digest is read back only while neither changed."""
    import hashlib

    text = json.dumps({"settings": store.settings.to_json(), "manifest": store.manifest.to_json()}, sort_keys=True)
    files = [p.stat() for p in store.path.rglob("*") if p.is_file()]
    stamp = f"{len(files)}:{sum(f.st_size for f in files)}:{max((f.st_mtime_ns for f in files), default=0)}"
    return hashlib.sha256(text.encode()).hexdigest() + ":" + stamp


def store_digest(path: str | Path) -> str:
    """A SHA-256 of what a store holds: its settings, its manifest and every committed row of every array, byte
    for byte. Two stores with one digest train the same model, so a run trained on one stands for a run on the
    other (``biroad bench --reuse``); collection is deterministic, so the same pool collected again on the same
    platform has the same digest. Computed once: it is kept beside the store, in ``<split>.zarr.digest.json``
    (where it can be written) and read back while the manifest and the store's files are as they were."""
    import hashlib

    store = open_dataset(path, check_values=False)
    key = _manifest_key(store)
    cache = store.path.with_name(store.path.name + DIGEST_SUFFIX)
    try:
        saved = json.loads(cache.read_text())
        if saved.get("manifest") == key and isinstance(saved.get("digest"), str):
            return saved["digest"]
    except (OSError, ValueError):
        pass
    h = hashlib.sha256(key.partition(":")[0].encode())
    for name in row_arrays(store.settings):
        h.update(name.encode())
        for start in range(0, store.num_rows, _DIGEST_ROWS):
            h.update(np.ascontiguousarray(store.read(name, slice(start, start + _DIGEST_ROWS))).tobytes())
    digest = h.hexdigest()
    with contextlib.suppress(OSError):  # a read-only store: computed again next time
        cache.write_text(json.dumps({"manifest": key, "digest": digest}) + "\n")
    return digest
