"""Run by ``test_lerobot.py`` with an interpreter that has the real ``lerobot`` package (it pins an older torch
than biroad's test environment): open an export with ``LeRobotDataset`` and compare it with what the store holds.

Usage: python lerobot_reader.py DATASET EXPECTED.npz MAX_PIXEL_ERROR
"""

from __future__ import annotations

import sys

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset


def main(root: str, expected: str, max_pixel_error: float) -> None:
    want = np.load(expected, allow_pickle=False)
    cams = [str(c) for c in want["cameras"]]
    ds = LeRobotDataset("biroad/export-under-test", root=root, video_backend="pyav")
    table = want["episodes"]  # (E, 5): task_id, role_config, seed, row_start, n_rows
    assert len(ds) == int(want["action"].shape[0]), (len(ds), want["action"].shape)
    assert ds.num_episodes == len(table), (ds.num_episodes, len(table))
    assert ds.meta.camera_keys == [f"observation.images.{c}" for c in cams], ds.meta.camera_keys
    episodes = ds.meta.episodes
    worst = 0.0
    for e, (task_id, cfg, seed, start, n) in enumerate(table):
        row = episodes[e]
        assert (row["dataset_from_index"], row["dataset_to_index"]) == (start, start + n), (e, row)
        assert row["role_config"] == ("base", "reversed")[cfg], (e, row["role_config"])
        assert row["seed"] == seed and row["biroad_task"] == str(want["tasks"][task_id]), (e, row)
        assert list(row["roles"]) == [str(r) for r in want["roles"][e]], (e, row["roles"])
        for i in range(start, start + n):
            item = ds[i]
            assert int(item["episode_index"]) == e and int(item["frame_index"]) == i - start, (i, item["frame_index"])
            assert item["task"] == str(want["instructions"][task_id]), item["task"]
            np.testing.assert_array_equal(item["action"].numpy(), want["action"][i])
            np.testing.assert_array_equal(item["observation.state"].numpy(), want["state"][i])
            for c, cam in enumerate(cams):
                np.testing.assert_array_equal(item[f"observation.depth.{cam}"].numpy(), want["depth"][i, c])
                np.testing.assert_array_equal(item[f"observation.extrinsics.{cam}"].numpy(), want["extrinsics"][i, c])
                image = item[f"observation.images.{cam}"].numpy()  # (3, H, W) in [0, 1]
                err = np.abs(image * 255.0 - want["rgb"][i, c].astype(np.float64)).mean()
                worst = max(worst, float(err))
    assert worst <= max_pixel_error, f"mean pixel error {worst:.3f} > {max_pixel_error}"
    print(f"ok: {len(ds)} frames, {ds.num_episodes} episodes, worst mean pixel error {worst:.3f}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], float(sys.argv[3]))
