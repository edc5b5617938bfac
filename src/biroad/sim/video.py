"""Videos of the scripted expert, so a user can watch a task (``biroad sim-demo``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from biroad.sim import constants as C
from biroad.sim.env import BimanualEnv
from biroad.sim.expert import ExpertResult, run_expert
from biroad.sim.render import Renderer

VIDEO_SUFFIXES = (".mp4", ".gif")


def record_expert_video(
    task: str,
    *,
    role_config: str,
    seed: int,
    out: str | Path,
    camera: str = C.FRONT,
    size: int = 256,
    fps: int = 25,
    overwrite: bool = False,
) -> tuple[Path, ExpertResult]:
    """Film the expert of episode ``(task, role_config, seed)`` from ``camera``; ``out`` is .mp4 or .gif.

    Frames are taken every 1/fps seconds of simulated time, so the video plays in real time.
    """
    out = Path(out)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"the video file must end in {' or '.join(VIDEO_SUFFIXES)}, got {out.name!r}")
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; choose another name or pass overwrite=True")
    if camera not in C.CAMERAS:
        raise ValueError(f"unknown camera {camera!r}; known cameras: {', '.join(C.CAMERAS)}")
    env = BimanualEnv(task, role_config=role_config, cameras=())
    renderer = Renderer(env.sim.model, size, size)
    cam_id = env.sim.cell.camera_ids[camera]
    frames: list[np.ndarray] = []
    period = 1.0 / fps
    next_t = [0.0]

    def grab() -> None:
        d = env.sim.cell.data
        if d.time + 1e-9 >= next_t[0]:
            rgb, _ = renderer.render(d, cam_id)
            frames.append(rgb.transpose(1, 2, 0))
            next_t[0] += period

    try:
        env.sim.executor.frame_callback = grab
        result = run_expert(task, role_config=role_config, seed=seed, env=env)
        frames.append(renderer.render(env.sim.cell.data, cam_id)[0].transpose(1, 2, 0))
        frames += [frames[-1]] * fps  # hold the last frame for a second
    finally:
        env.sim.executor.frame_callback = None
        renderer.close()
        env.close()
    import imageio.v2 as imageio

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.tmp{out.suffix}")
    if out.suffix.lower() == ".gif":
        imageio.mimwrite(tmp, frames, duration=1000 * period, loop=0)
    else:
        imageio.mimwrite(tmp, frames, fps=fps, macro_block_size=1)
    tmp.replace(out)
    return out, result
