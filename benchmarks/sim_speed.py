"""Speed and reliability of the MuJoCo suite, measured in one run on this machine.

Prints, per task and configuration:
  * physics steps per second (both arms holding still, objects resting);
  * milliseconds per 128 x 128 RGB-D camera (one render pass read as RGB and depth), and with the
    world-frame point cloud computed as well;
  * wall seconds per expert episode with the 3 default cameras recorded at every keypose, and the
    same per 6 keyposes;
  * expert success over ``--seeds`` seeds (default 100).

Usage: ``OMP_NUM_THREADS=1 python benchmarks/sim_speed.py [--seeds 100] [--tasks handover ...]``
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from biroad import sim
from biroad.sim import constants as C
from biroad.sim.render import camera_extrinsics, depth_to_points


def physics_rate(env: sim.BimanualEnv, steps: int = 4000) -> float:
    env.reset(seed=0)
    m, d = env.sim.model, env.sim.cell.data
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(m, d)
    return steps / (time.perf_counter() - t0)


def camera_ms(env: sim.BimanualEnv, reps: int = 100) -> tuple[float, float]:
    env.reset(seed=0)
    env._observe()  # creates the renderer
    r, d = env._renderer, env.sim.cell.data
    cams = [env.sim.cell.camera_ids[c] for c in env.cameras]
    t0 = time.perf_counter()
    for i in range(reps):
        r.render(d, cams[i % len(cams)])
    render = (time.perf_counter() - t0) / reps
    t0 = time.perf_counter()
    for i in range(reps):
        cid = cams[i % len(cams)]
        _, depth = r.render(d, cid)
        depth_to_points(depth, r.intrinsics(cid), camera_extrinsics(d, cid))
    with_pcd = (time.perf_counter() - t0) / reps
    return 1e3 * render, 1e3 * with_pcd


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=100, help="expert episodes per task and configuration")
    parser.add_argument("--timed-episodes", type=int, default=10, help="episodes timed with cameras")
    parser.add_argument("--tasks", nargs="*", default=None, help="tasks (default: all registered)")
    args = parser.parse_args()
    tasks = args.tasks or sim.list_tasks()
    print(
        f"mujoco {mujoco.__version__}, MUJOCO_GL={os.environ['MUJOCO_GL']}, OMP_NUM_THREADS="
        f"{os.environ['OMP_NUM_THREADS']}, one process"
    )
    header = (
        "task",
        "config",
        "physics steps/s",
        "ms/camera RGB-D",
        "ms/camera +pcd",
        "s/episode (3 cams)",
        "keyposes",
        "s per 6 keyposes",
        "expert success",
    )
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for task in tasks:
        for cfg in C.ROLE_CONFIGS:
            env = sim.make(task, role_config=cfg, cameras=C.DEFAULT_CAMERAS, image_size=128)
            rate = physics_rate(env)
            render_ms, pcd_ms = camera_ms(env)
            times, steps = [], []
            for seed in range(args.timed_episodes):
                t0 = time.perf_counter()
                res = sim.run_expert(task, role_config=cfg, seed=seed, env=env)
                times.append(time.perf_counter() - t0)
                steps.append(res.steps)
            env.close()
            fast = sim.make(task, role_config=cfg, cameras=())
            ok = sum(sim.run_expert(task, role_config=cfg, seed=s, env=fast).success for s in range(args.seeds))
            per_ep, k = float(np.mean(times)), float(np.mean(steps))
            print(
                f"| {task} | {cfg} | {rate:,.0f} | {render_ms:.2f} | {pcd_ms:.2f} | {per_ep:.3f} | {k:.1f} | "
                f"{per_ep * 6 / k:.3f} | {ok}/{args.seeds} ({100 * ok / args.seeds:.0f}%) |"
            )


if __name__ == "__main__":
    main()
