"""LeRobot datasets (format v3.0): export a demonstration store, import one back.

One LeRobot frame per store row (a keypose transition). Features, per camera ``<cam>``::

    observation.images.<cam>      video (H, W, 3)   one stream per camera, episodes back to back
    observation.depth.<cam>       float16 (H, W)    metres (z-depth), as the store holds it
    observation.intrinsics.<cam>  float32 (3, 3)
    observation.extrinsics.<cam>  float32 (4, 4)    camera-to-world, OpenCV axes
    observation.state             float32 (16,)     both arms' end-effector pose now (left 8, right 8)
    action                        float32 (16,)     the next keypose of both arms
    task                                            the instruction (LeRobot's task string)

The episode table (``meta/episodes``) gains ``biroad_task``, ``role_config`` ("base"/"reversed"), ``roles``
(the left and the right arm's role) and ``seed``; ``meta/biroad.json`` keeps what else the store knew (its
settings, attributes and the expert's failed seeds), so an import gives the store back. The proprioception
history is not exported: a row's history is the state of the episode's previous rows (oldest first, the
first repeated), so the import rebuilds it for any ``nhist``.

Written with pyarrow and imageio-ffmpeg (no ``lerobot`` import, which pins an older torch); read by
``lerobot.datasets.lerobot_dataset.LeRobotDataset`` (tested against the real package).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from biroad.constants import ARMS, BASE, KEYPOSE_DIM, REVERSED
from biroad.data.store import DemoStore, StoreError, StoreSettings, open_dataset

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder (LeRobot's default)
DATA_FILE_MB = 100  # a data file holds episodes up to about this size (LeRobot's default)
VIDEO_FILE_MB = 200
STATS_FRAMES = 500  # image and depth statistics from at most this many evenly spaced frames (LeRobot samples too)
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
BIROAD_META = "meta/biroad.json"
POSE_NAMES = ("x", "y", "z", "qx", "qy", "qz", "qw", "gripper_open")

# name: (ffmpeg encoder, pixel format, extra ffmpeg options, LeRobot's "video.codec")
VIDEO_CODECS: dict[str, tuple[str, str, list[str], str]] = {
    # what browsers and LeRobot's visualiser play; colours change by a few levels (4:2:0 chroma)
    "h264": ("libx264", "yuv420p", ["-crf", "18", "-preset", "medium"], "h264"),
    # bit-exact RGB frames (a round trip gives the store back to the byte), larger files
    "lossless": ("libx264rgb", "rgb24", ["-qp", "0", "-preset", "medium"], "h264"),
    # LeRobot's own default
    "av1": ("libsvtav1", "yuv420p", ["-crf", "30"], "av1"),
}
DEFAULT_VIDEO_CODEC = "h264"


def _pa():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as e:  # pragma: no cover - the extra is part of dev
        raise RuntimeError("LeRobot export and import need pyarrow: pip install 'biroad[lerobot]'") from e
    return pa, pq


def state_names() -> list[str]:
    return [f"{arm}_{n}" for arm in ARMS for n in POSE_NAMES]


def image_key(cam: str) -> str:
    return f"observation.images.{cam}"


def _features(s: StoreSettings, fps: int, codec: str) -> dict[str, dict[str, Any]]:
    h = s.image_size
    _, pix_fmt, _, codec_name = VIDEO_CODECS[codec]
    features: dict[str, dict[str, Any]] = {}
    for cam in s.cameras:
        features[image_key(cam)] = {
            "dtype": "video",
            "shape": [h, h, 3],
            "names": ["height", "width", "channels"],
            "info": {
                "video.height": h,
                "video.width": h,
                "video.codec": codec_name,
                "video.pix_fmt": pix_fmt,
                "video.is_depth_map": False,
                "video.fps": fps,
                "video.channels": 3,
                "has_audio": False,
            },
        }
    for cam in s.cameras:
        features[f"observation.depth.{cam}"] = {"dtype": "float16", "shape": [h, h], "names": ["height", "width"]}
        features[f"observation.intrinsics.{cam}"] = {"dtype": "float32", "shape": [3, 3], "names": None}
        features[f"observation.extrinsics.{cam}"] = {"dtype": "float32", "shape": [4, 4], "names": None}
    pose = {"dtype": "float32", "shape": [2 * KEYPOSE_DIM], "names": state_names()}
    features["observation.state"] = dict(pose)
    features["action"] = dict(pose)
    for name, dtype in (
        ("timestamp", "float32"),
        ("frame_index", "int64"),
        ("episode_index", "int64"),
        ("index", "int64"),
        ("task_index", "int64"),
    ):
        features[name] = {"dtype": dtype, "shape": [1], "names": None}
    return features


def _hf_feature(ft: dict[str, Any]) -> dict[str, Any]:
    """The Hugging Face ``datasets`` description of a non-video feature (the data files' schema metadata)."""
    shape = ft["shape"]
    if shape == [1]:
        return {"dtype": ft["dtype"], "_type": "Value"}
    if len(shape) == 1:
        return {"feature": {"dtype": ft["dtype"], "_type": "Value"}, "length": shape[0], "_type": "List"}
    return {"shape": shape, "dtype": ft["dtype"], "_type": f"Array{len(shape)}D"}


def _nested(pa, values: np.ndarray):
    """An arrow column of rows of shape ``values.shape[1:]``: fixed-size lists for vectors, nested lists for
    matrices (the storage of ``datasets``' ``Array2D``)."""
    n = values.shape[0]
    flat = pa.array(np.ascontiguousarray(values).reshape(-1))
    if values.ndim == 2:
        return pa.FixedSizeListArray.from_arrays(flat, values.shape[1])
    rows, cols = values.shape[1], values.shape[2]
    inner = pa.ListArray.from_arrays(pa.array(np.arange(0, n * rows * cols + 1, cols, dtype=np.int32)), flat)
    return pa.ListArray.from_arrays(pa.array(np.arange(0, n * rows + 1, rows, dtype=np.int32)), inner)


def _stats(values: np.ndarray, axis: int | tuple[int, ...], keepdims: bool) -> dict[str, Any]:
    v = values.astype(np.float64)
    out = {
        "min": v.min(axis=axis, keepdims=keepdims),
        "max": v.max(axis=axis, keepdims=keepdims),
        "mean": v.mean(axis=axis, keepdims=keepdims),
        "std": v.std(axis=axis, keepdims=keepdims),
        "count": np.array([values.shape[0]]),
    }
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = np.quantile(v, q, axis=axis, keepdims=keepdims)
    if keepdims:  # per channel: (3, 1, 1), without the frame axis
        out = {k: x if k == "count" else x[0] for k, x in out.items()}
    return {k: np.asarray(x).tolist() for k, x in out.items()}


def _sample_rows(n: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, STATS_FRAMES)).round().astype(np.int64))


@dataclass(frozen=True)
class _File:
    """Episodes written to one data file (and one video file per camera)."""

    number: int  # over all files: chunk = number // CHUNKS_SIZE, file = number % CHUNKS_SIZE
    episodes: tuple[int, ...]

    @property
    def chunk_index(self) -> int:
        return self.number // CHUNKS_SIZE

    @property
    def file_index(self) -> int:
        return self.number % CHUNKS_SIZE

    def path(self, pattern: str, **kw: str) -> str:
        return pattern.format(chunk_index=self.chunk_index, file_index=self.file_index, **kw)


def _group_files(lengths: np.ndarray, bytes_per_frame: int) -> list[_File]:
    per_file = max(1, int(DATA_FILE_MB * 2**20 // max(bytes_per_frame, 1)))  # frames per data file
    files, current, frames = [], [], 0
    for e, n in enumerate(lengths):
        if current and frames + n > per_file:
            files.append(_File(len(files), tuple(current)))
            current, frames = [], 0
        current.append(e)
        frames += int(n)
    if current:
        files.append(_File(len(files), tuple(current)))
    return files


def _encode_video(path: Path, frames: Iterator[np.ndarray], size: int, fps: int, codec: str) -> None:
    import imageio_ffmpeg

    enc, pix_fmt, params, _ = VIDEO_CODECS[codec]
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = imageio_ffmpeg.write_frames(
        str(path),
        (size, size),
        fps=fps,
        codec=enc,
        pix_fmt_in="rgb24",
        pix_fmt_out=pix_fmt,
        quality=None,
        macro_block_size=1,
        output_params=[*params, "-g", "2", "-movflags", "+faststart"],  # a key frame every 2: fast seeking
        ffmpeg_log_level="error",
    )
    writer.send(None)
    for frame in frames:
        writer.send(np.ascontiguousarray(frame))
    writer.close()


def _decode_video(path: Path, size: int) -> np.ndarray:
    """Every frame of ``path`` as ``(N, H, W, 3)`` uint8."""
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path), pix_fmt="rgb24")
    meta = next(reader)
    if tuple(meta["size"]) != (size, size):
        raise StoreError(f"{path}: video frames are {meta['size']}, the dataset's features say {size} x {size}")
    frames = [np.frombuffer(f, dtype=np.uint8).reshape(size, size, 3) for f in reader]
    return np.stack(frames) if frames else np.zeros((0, size, size, 3), np.uint8)


def export_lerobot(
    store: str | Path | DemoStore,
    out: str | Path,
    *,
    fps: int = 10,
    codec: str = DEFAULT_VIDEO_CODEC,
    robot_type: str = "biroad_bimanual_panda",
) -> Path:
    """Write the store as a LeRobot v3.0 dataset in ``out`` (a new folder; an existing one is refused).

    ``fps`` only spaces the frames on the video's clock: a frame is a keypose, not a time step. The folder is
    written beside ``out`` and renamed into place when complete, so a failed export leaves nothing named ``out``.
    """
    pa, pq = _pa()
    if codec not in VIDEO_CODECS:
        raise ValueError(f"unknown video codec {codec!r}; choose one of {sorted(VIDEO_CODECS)}")
    if not isinstance(fps, int) or isinstance(fps, bool) or fps < 1:
        raise ValueError(f"fps must be a positive integer (e.g. 10), got {fps!r}")
    s = store if isinstance(store, DemoStore) else open_dataset(store)
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out} exists; export into a new folder (nothing was written)")
    if s.num_rows == 0:
        raise StoreError(f"{s.path} holds no episodes; nothing to export")
    h = s.settings.image_size
    if codec != "lossless" and h % 2:
        raise ValueError(f"{codec} video needs an even image size, the store's is {h}; use codec='lossless'")
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)  # our own leftover of an interrupted export
    tmp.mkdir(parents=True)

    settings, table = s.settings, s.manifest.episode_array()
    features = _features(settings, fps, codec)
    instructions = s.attrs.get("instructions", {})
    task_strings = [str(instructions.get(t, t)) for t in settings.tasks]
    unique_tasks = list(dict.fromkeys(task_strings))
    role_names = s.attrs.get("roles", {})
    cams = settings.cameras
    lengths = table[:, 4]
    per_frame = len(cams) * (h * h * 2 + 9 * 4 + 16 * 4) + 2 * 16 * 4 + 40
    files = _group_files(lengths, per_frame)

    proprio = s.read("proprio")
    states = proprio[:, -1].reshape(-1, 2 * KEYPOSE_DIM)
    actions = s.read("action")[:, 0].reshape(-1, 2 * KEYPOSE_DIM)
    row_roles = s.read("roles")  # (N, 2): read once, not per episode
    episode_rows = []
    for f in files:
        start, stop = int(table[f.episodes[0], 3]), int(table[f.episodes[-1], 3] + table[f.episodes[-1], 4])
        rows = slice(start, stop)
        frame_index = np.concatenate([np.arange(table[e, 4]) for e in f.episodes]).astype(np.int64)
        episode_index = np.repeat(np.array(f.episodes, dtype=np.int64), lengths[list(f.episodes)])
        task_index = np.array([unique_tasks.index(task_strings[table[e, 0]]) for e in episode_index], np.int64)
        columns: dict[str, Any] = {}
        depth, intr, extr = s.read("depth", rows), s.read("intrinsics", rows), s.read("extrinsics", rows)
        for c, cam in enumerate(cams):
            columns[f"observation.depth.{cam}"] = _nested(pa, depth[:, c])
            columns[f"observation.intrinsics.{cam}"] = _nested(pa, intr[:, c])
            columns[f"observation.extrinsics.{cam}"] = _nested(pa, extr[:, c])
        columns["observation.state"] = _nested(pa, states[rows])
        columns["action"] = _nested(pa, actions[rows])
        columns["timestamp"] = pa.array((frame_index / fps).astype(np.float32))
        columns["frame_index"] = pa.array(frame_index)
        columns["episode_index"] = pa.array(episode_index)
        columns["index"] = pa.array(np.arange(start, stop, dtype=np.int64))
        columns["task_index"] = pa.array(task_index)
        hf = {k: _hf_feature(features[k]) for k in columns}
        meta = {b"huggingface": json.dumps({"info": {"features": hf}}).encode()}
        path = tmp / f.path(DATA_PATH)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(columns).replace_schema_metadata(meta), path)
        rgb = s.read("rgb", rows)  # (n, ncam, 3, H, W)
        for c, cam in enumerate(cams):
            frames = (rgb[i, c].transpose(1, 2, 0) for i in range(rgb.shape[0]))
            _encode_video(tmp / f.path(VIDEO_PATH, video_key=image_key(cam)), frames, h, fps, codec)
        before = 0
        for e in f.episodes:
            t, cfg, seed, row_start, n = (int(v) for v in table[e])
            ep: dict[str, Any] = {
                "episode_index": e,
                "tasks": [task_strings[t]],
                "length": n,
                "data/chunk_index": f.chunk_index,
                "data/file_index": f.file_index,
                "dataset_from_index": row_start,
                "dataset_to_index": row_start + n,
            }
            for cam in cams:
                key = f"videos/{image_key(cam)}"
                ep[f"{key}/chunk_index"] = f.chunk_index
                ep[f"{key}/file_index"] = f.file_index
                ep[f"{key}/from_timestamp"] = before / fps
                ep[f"{key}/to_timestamp"] = (before + n) / fps
            roles = role_names.get(settings.tasks[t], ["", ""])
            first_row_roles = row_roles[row_start]
            ep["meta/episodes/chunk_index"] = 0
            ep["meta/episodes/file_index"] = 0
            ep["biroad_task"] = settings.tasks[t]
            ep["role_config"] = (BASE, REVERSED)[cfg]
            ep["roles"] = [str(roles[int(r)]) if int(r) < len(roles) else str(int(r)) for r in first_row_roles]
            ep["seed"] = seed
            episode_rows.append(ep)
            before += n

    # the episode table
    ep_path = tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
    ep_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(episode_rows), ep_path)
    # the tasks table: LeRobot reads it with pandas, the task string as the index
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64"},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object"},
        ],
    }
    tasks_table = pa.table(
        {"task_index": pa.array(np.arange(len(unique_tasks), dtype=np.int64)), "__index_level_0__": unique_tasks}
    )
    pq.write_table(
        tasks_table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()}), tmp / "meta/tasks.parquet"
    )
    _write_json(tmp / "meta/stats.json", _dataset_stats(s, features, states, actions, fps, table))
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": len(table),
        "total_frames": int(s.num_rows),
        "total_tasks": len(unique_tasks),
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_MB,
        "video_files_size_in_mb": VIDEO_FILE_MB,
        "fps": fps,
        "splits": {"train": f"0:{len(table)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": features,
    }
    _write_json(tmp / "meta/info.json", info, indent=4)
    _write_json(
        tmp / BIROAD_META,
        {
            "format": "biroad-lerobot-export",
            "store": {k: v for k, v in s.attrs.items()},
            "failures": [list(x) for x in s.manifest.failures],
        },
        indent=1,
    )
    tmp.rename(out)
    return out


def _dataset_stats(s: DemoStore, features, states, actions, fps, table) -> dict[str, Any]:
    """``meta/stats.json`` as LeRobot computes it: per channel in [0, 1] for videos, per element otherwise."""
    sample = _sample_rows(s.num_rows)
    rgb, depth = s.read("rgb", sample), s.read("depth", sample)
    intr, extr = s.read("intrinsics"), s.read("extrinsics")
    frame_index = np.concatenate([np.arange(n) for n in table[:, 4]])
    episode_index = np.repeat(np.arange(len(table)), table[:, 4])
    out: dict[str, Any] = {}
    for c, cam in enumerate(s.settings.cameras):
        out[image_key(cam)] = _stats(rgb[:, c] / 255.0, axis=(0, 2, 3), keepdims=True)
        out[f"observation.depth.{cam}"] = _stats(depth[:, c], axis=0, keepdims=False)
        out[f"observation.intrinsics.{cam}"] = _stats(intr[:, c], axis=0, keepdims=False)
        out[f"observation.extrinsics.{cam}"] = _stats(extr[:, c], axis=0, keepdims=False)
    out["observation.state"] = _stats(states, axis=0, keepdims=False)
    out["action"] = _stats(actions, axis=0, keepdims=False)
    for name, v in (
        ("timestamp", frame_index / fps),
        ("frame_index", frame_index),
        ("episode_index", episode_index),
        ("index", np.arange(s.num_rows)),
        ("task_index", table[episode_index, 0]),
    ):
        out[name] = _stats(np.asarray(v, dtype=np.float64)[:, None], axis=0, keepdims=False)
    return out


def _write_json(path: Path, data: Any, indent: int | None = None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=indent, ensure_ascii=False))


# -- import ------------------------------------------------------------------------------------------------


def _column(table, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
    col = table.column(name).combine_chunks()
    while hasattr(col, "storage"):  # an extension type (datasets' ArrayXD) read by its storage
        col = col.storage
    for _ in shape:
        col = col.flatten()
    values = col.to_numpy(zero_copy_only=False).astype(dtype, copy=False)
    return values.reshape(len(table), *shape)


def import_lerobot(src: str | Path, out: str | Path, *, nhist: int | None = None, split: str | None = None) -> Path:
    """Read a LeRobot v3.0 dataset with biroad's features (``export_lerobot``'s layout) into a new store ``out``.

    Needs per camera the video, depth, intrinsics and extrinsics (biroad's policies read point clouds), the
    16-value ``observation.state`` and ``action``, and per episode ``biroad_task``, ``role_config`` and ``seed``;
    ``roles`` is optional. ``nhist`` (default: the exporting store's, else 3) sets the proprioception history.
    """
    pa, pq = _pa()
    src, out = Path(src), Path(out)
    info_path = src / "meta/info.json"
    if not info_path.is_file():
        raise FileNotFoundError(f"no LeRobot dataset at {src} (no meta/info.json)")
    if out.exists():
        raise FileExistsError(f"{out} exists; import into a new store path (nothing was written)")
    info = json.loads(info_path.read_text())
    if not str(info.get("codebase_version", "")).startswith("v3"):
        raise StoreError(
            f"{src}: LeRobot format {info.get('codebase_version')!r}; this reads v3.0 (convert older datasets with "
            "lerobot's convert_dataset_v21_to_v30)"
        )
    features = info["features"]
    cams = tuple(k.removeprefix("observation.images.") for k in features if k.startswith("observation.images."))
    need = ["observation.state", "action"] + [
        f"observation.{kind}.{cam}" for cam in cams for kind in ("depth", "intrinsics", "extrinsics")
    ]
    missing = [k for k in need if k not in features]
    if not cams or missing:
        raise StoreError(
            f"{src}: biroad needs the features {missing or ['observation.images.<camera>']} (see "
            "biroad.data.lerobot's docstring for the layout)"
        )
    for k in ("observation.state", "action"):
        if list(features[k]["shape"]) != [2 * KEYPOSE_DIM]:
            raise StoreError(f"{src}: {k} has shape {features[k]['shape']}, expected [16] (left 8, right 8)")
    h = int(features[image_key(cams[0])]["shape"][0])
    for cam in cams:
        if list(features[image_key(cam)]["shape"][:2]) != [h, h]:
            raise StoreError(f"{src}: biroad stores square images of one size; {cam} is {features[image_key(cam)]}")
    extra = json.loads((src / BIROAD_META).read_text()) if (src / BIROAD_META).is_file() else {}
    attrs = dict(extra.get("store", {}))
    old = StoreSettings.from_json(attrs["settings"]) if "settings" in attrs else None

    episodes = pq.read_table(sorted((src / "meta/episodes").glob("*/*.parquet"))).sort_by("episode_index")
    ep = episodes.to_pydict()
    for k in ("biroad_task", "role_config", "seed"):
        if k not in ep:
            raise StoreError(
                f"{src}: the episode table lacks the column {k!r} (biroad needs each episode's task "
                "family, role configuration and seed)"
            )
    tasks = tuple(old.tasks) if old else tuple(dict.fromkeys(ep["biroad_task"]))
    roles_attr = attrs.get("roles") or _roles_from_episodes(ep, tasks)
    nhist = int(nhist if nhist is not None else (old.nhist if old else 3))
    settings = StoreSettings(
        split=split or (old.split if old else "train"),
        tasks=tasks,
        cameras=cams,
        image_size=h,
        nhist=nhist,
        perturb=old.perturb if old else 0.0,
        experts=old.experts if old else (),
        push_scale=old.push_scale if old else 0.0,
    )
    if not attrs.get("instructions"):
        attrs["instructions"] = {t: tasks_of[0] for t, tasks_of in zip(ep["biroad_task"], ep["tasks"], strict=True)}
    meta = {k: v for k, v in attrs.items() if k not in ("format", "schema_version", "biroad_version", "settings")}
    meta["roles"] = roles_attr
    meta["imported_from"] = str(src)

    data_files = sorted((src / "data").glob("*/*.parquet"))
    data = pq.read_table(data_files).sort_by("index")
    frame_episode = data.column("episode_index").to_numpy()
    store = DemoStore.create_or_open(out, settings, meta)
    videos: dict[str, tuple[tuple[int, int], np.ndarray]] = {}  # per camera: the file decoded last
    for i, e in enumerate(ep["episode_index"]):
        rows = np.flatnonzero(frame_episode == e)
        n = int(ep["length"][i])
        if len(rows) != n:
            raise StoreError(f"{src}: episode {e} has {len(rows)} frames in data/, its table says {n}")
        part = data.take(pa.array(rows))
        rgb = np.empty((n, len(cams), 3, h, h), np.uint8)
        for c, cam in enumerate(cams):
            key = f"videos/{image_key(cam)}"
            file_key = (int(ep[f"{key}/chunk_index"][i]), int(ep[f"{key}/file_index"][i]))
            if cam not in videos or videos[cam][0] != file_key:  # files hold consecutive episodes
                path = src / info["video_path"].format(
                    video_key=image_key(cam), chunk_index=file_key[0], file_index=file_key[1]
                )
                videos[cam] = (file_key, _decode_video(path, h))
            first = round(float(ep[f"{key}/from_timestamp"][i]) * info["fps"])
            frames = videos[cam][1][first : first + n]
            if len(frames) != n:
                raise StoreError(f"{src}: the {cam} video lacks frames of episode {e}")
            rgb[:, c] = frames.transpose(0, 3, 1, 2)
        states = _column(part, "observation.state", (2 * KEYPOSE_DIM,), np.float32).reshape(n, 2, KEYPOSE_DIM)
        hist = np.stack([states[np.clip(np.arange(t - nhist + 1, t + 1), 0, None)] for t in range(n)])
        t = tasks.index(ep["biroad_task"][i])
        cfg = (BASE, REVERSED).index(ep["role_config"][i])
        role_list = roles_attr[tasks[t]]
        names = ep["roles"][i] if "roles" in ep else list(role_list if cfg == 0 else role_list[::-1])
        rows_out = {
            "rgb": rgb,
            "depth": np.stack([_column(part, f"observation.depth.{cam}", (h, h), np.float16) for cam in cams], axis=1),
            "intrinsics": np.stack(
                [_column(part, f"observation.intrinsics.{cam}", (3, 3), np.float32) for cam in cams], axis=1
            ),
            "extrinsics": np.stack(
                [_column(part, f"observation.extrinsics.{cam}", (4, 4), np.float32) for cam in cams], axis=1
            ),
            "proprio": hist,
            "action": _column(part, "action", (2 * KEYPOSE_DIM,), np.float32).reshape(n, 1, 2, KEYPOSE_DIM),
            "task_id": np.full(n, t, np.int16),
            "role_config": np.full(n, cfg, np.int8),
            "step": np.arange(n, dtype=np.int16),
            "seed": np.full(n, int(ep["seed"][i]), np.int64),
            "roles": np.tile(np.array([role_list.index(r) for r in names], np.int8), (n, 1)),
        }
        store.append_episode(rows_out, task_id=t, role_config=cfg, seed=int(ep["seed"][i]))
    for task_id, cfg, seed, reason in extra.get("failures", []):
        store.record_failure(task_id=int(task_id), role_config=int(cfg), seed=int(seed), reason=str(reason))
    open_dataset(out)  # what was written reads back
    return out


def _roles_from_episodes(ep: dict[str, list], tasks: tuple[str, ...]) -> dict[str, list[str]]:
    """Each family's roles in base order (left arm's first), from a base episode's ``roles``."""
    if "roles" not in ep:
        raise StoreError("the episode table has no 'roles' column and the dataset no meta/biroad.json naming them")
    out: dict[str, list[str]] = {}
    for task, cfg, roles in zip(ep["biroad_task"], ep["role_config"], ep["roles"], strict=True):
        if task not in out:
            out[task] = list(roles) if cfg == BASE else list(roles)[::-1]
    missing = [t for t in tasks if t not in out]
    if missing:
        raise StoreError(f"no episode names the roles of {missing}")
    return out
