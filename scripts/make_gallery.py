"""Render the README's task gallery: for each task, the base (top) and reversed (bottom) configuration
seen from the front and overhead cameras, after the expert's third keypose (the roles are visible then).

Usage: ``python scripts/make_gallery.py [--out docs/images] [--size 192] [--seed 1]``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import imageio.v2 as imageio
import numpy as np

from biroad import sim
from biroad.sim import constants as C

VIEWS = (C.FRONT, C.OVERHEAD)


def still(task: str, cfg: str, seed: int, size: int, keyposes: int) -> np.ndarray:
    env = sim.make(task, role_config=cfg, cameras=VIEWS, image_size=size)
    obs, _ = env.reset(seed=seed)
    for _, by_role in zip(range(keyposes), env.sim.task.expert(env.sim.view, env.sim.scene), strict=False):
        obs, *_ = env.step(env.sim.view.to_action(by_role))
    env.close()
    return np.concatenate(list(obs[C.RGB].transpose(0, 2, 3, 1)), axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="docs/images")
    parser.add_argument("--size", type=int, default=192)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--keyposes", type=int, default=3)
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for task in sim.list_tasks():
        rows = [still(task, cfg, args.seed, args.size, args.keyposes) for cfg in C.ROLE_CONFIGS]
        path = out / f"{task}.png"
        imageio.imwrite(path, np.concatenate(rows, axis=0))
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
