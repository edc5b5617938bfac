"""LeRobot v3.0 export and import: the round trip gives the store back, and the real ``lerobot`` reads the export."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from biroad.data import StoreError, open_dataset, store_path
from biroad.data.lerobot import export_lerobot, import_lerobot

ARRAYS = ("rgb", "depth", "intrinsics", "extrinsics", "proprio", "action", "task_id", "role_config", "episode",
          "step", "seed", "roles")  # fmt: skip
READER = Path(__file__).with_name("lerobot_reader.py")


@pytest.fixture(scope="module")
def exported(tiny_store, tmp_path_factory):
    """The tiny training store exported twice: lossless (bit-exact frames) and with the default h264."""
    root = tmp_path_factory.mktemp("lerobot")
    store = store_path(tiny_store, "train")
    return {codec: export_lerobot(store, root / codec, codec=codec) for codec in ("lossless", "h264")}


def test_the_export_has_lerobots_layout(exported, tiny_store):
    s = open_dataset(store_path(tiny_store, "train"))
    out = exported["h264"]
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (s.num_episodes, s.num_rows, 1)
    for cam in s.settings.cameras:
        assert info["features"][f"observation.images.{cam}"]["dtype"] == "video"
        assert (out / f"videos/observation.images.{cam}/chunk-000/file-000.mp4").is_file()
    assert info["features"]["action"]["shape"] == [16] and info["features"]["action"]["names"][0] == "left_x"
    stats = json.loads((out / "meta/stats.json").read_text())
    np.testing.assert_allclose(stats["action"]["mean"], s.read("action")[:, 0].reshape(-1, 16).mean(0), rtol=1e-6)
    assert np.array(stats["observation.images.front"]["mean"]).shape == (3, 1, 1)
    for name in ("data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet", "meta/tasks.parquet"):
        assert (out / name).is_file()


@pytest.mark.slow
def test_import_gives_the_store_back(exported, tiny_store, tmp_path):
    a = open_dataset(store_path(tiny_store, "train"))
    for codec, src in exported.items():
        b = open_dataset(import_lerobot(src, tmp_path / f"{codec}.zarr"))
        assert b.settings == a.settings and b.manifest.episodes == a.manifest.episodes
        assert b.manifest.failures == a.manifest.failures
        assert {k: v for k, v in b.attrs.items() if k != "imported_from"} == a.attrs
        for name in ARRAYS:
            x, y = a.read(name), b.read(name)
            if name == "rgb" and codec == "h264":  # 4:2:0 chroma and quantisation: a few levels at 32 x 32
                assert x.shape == y.shape and np.abs(x.astype(float) - y).mean() < 6.0
            else:
                np.testing.assert_array_equal(x, y, err_msg=f"{codec}: {name}")


@pytest.mark.slow
def test_import_rebuilds_the_history_for_another_nhist(exported, tiny_store, tmp_path):
    a = open_dataset(store_path(tiny_store, "train"))
    b = open_dataset(import_lerobot(exported["lossless"], tmp_path / "h1.zarr", nhist=1))
    assert b.settings.nhist == 1
    np.testing.assert_array_equal(b.read("proprio")[:, 0], a.read("proprio")[:, -1])


def test_nothing_is_overwritten_and_bad_input_is_named(exported, tiny_store, tmp_path):
    store = store_path(tiny_store, "train")
    with pytest.raises(FileExistsError, match="exists"):
        export_lerobot(store, exported["h264"])
    target = tmp_path / "kept.zarr"
    target.mkdir()
    with pytest.raises(FileExistsError, match="exists"):
        import_lerobot(exported["h264"], target)
    with pytest.raises(ValueError, match="codec"):
        export_lerobot(store, tmp_path / "x", codec="mpeg1")
    broken = tmp_path / "broken"
    shutil.copytree(exported["h264"], broken)
    info = json.loads((broken / "meta/info.json").read_text())
    del info["features"]["observation.depth.front"]
    (broken / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(StoreError, match=r"observation\.depth\.front"):
        import_lerobot(broken, tmp_path / "b.zarr")
    assert not (tmp_path / "b.zarr").exists()


def _lerobot_python() -> str:
    """The interpreter with the real ``lerobot``: ``BIROAD_LEROBOT_PYTHON``, else the repository's .venv-lerobot
    (``bash scripts/setup_lerobot.sh`` makes it; lerobot pins an older torch than this environment's)."""
    python = os.environ.get("BIROAD_LEROBOT_PYTHON") or str(Path(__file__).parents[2] / ".venv-lerobot/bin/python")
    if not Path(python).is_file():
        if reason := os.environ.get("BIROAD_LEROBOT_UNAVAILABLE"):  # .ci/run sets it when the disk cannot hold it
            pytest.skip(f"no LeRobot environment: {reason}")
        if os.environ.get("CI"):
            pytest.fail(f"CI must test against the real lerobot; no interpreter at {python} (.ci/run makes one)")
        pytest.skip("no LeRobot environment: run 'bash scripts/setup_lerobot.sh' (or set BIROAD_LEROBOT_PYTHON)")
    return python


@pytest.mark.slow
@pytest.mark.parametrize(("codec", "max_pixel_error"), [("lossless", 1e-3), ("h264", 6.0)])
def test_the_real_lerobot_reads_the_export(exported, tiny_store, tmp_path, codec, max_pixel_error):
    python = _lerobot_python()
    s = open_dataset(store_path(tiny_store, "train"))
    table = s.manifest.episode_array()
    roles = s.attrs["roles"]
    expected = tmp_path / "expected.npz"
    np.savez(
        expected,
        cameras=np.array(s.settings.cameras),
        tasks=np.array(s.tasks),
        instructions=np.array([s.attrs["instructions"][t] for t in s.tasks]),
        episodes=table,
        roles=np.array(
            [[roles[s.tasks[t]][r] for r in s.read("roles", slice(start, start + 1))[0]] for t, _, _, start, _ in table]
        ),
        action=s.read("action")[:, 0].reshape(-1, 16),
        state=s.read("proprio")[:, -1].reshape(-1, 16),
        rgb=s.read("rgb"),
        depth=s.read("depth"),
        extrinsics=s.read("extrinsics"),
    )
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "HF_HOME": str(tmp_path / "hf")}
    proc = subprocess.run(
        [python, str(READER), str(exported[codec]), str(expected), str(max_pixel_error)],
        capture_output=True, text=True, env=env, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert proc.stdout.startswith("ok:"), proc.stdout
