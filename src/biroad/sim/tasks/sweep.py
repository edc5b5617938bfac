"""Sweep to dustpan: one arm sweeps the dirt with a broom, the other holds the dustpan.

The broom lies on the table behind five pieces of dirt, its head's broad face towards them; the dustpan
lies beyond the dirt, its open front (a 3 mm lip the dirt rolls over) facing the broom. Which tool is
nearer which arm decides the roles. Base configuration: the broom is in the left half, so the left arm
(role 0, *sweeper*) takes the broom by its handle and sweeps to the right; the right arm (role 1,
*holder*) takes the dustpan by its handle and holds it in place. Reversed: the mirror image.

Success: every piece of dirt lies in the dustpan.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import mujoco
import numpy as np

from biroad.sim import constants as C
from biroad.sim.geometry import top_down, yaw_quat
from biroad.sim.tasks.base import SceneView, Task, keypose_row, register_task
from biroad.sim.workcell import OBJECT_AFFINITY, OBJECT_BIT

BROOM, PAN = "broom", "dustpan"
N_DIRT = 5
DIRT = tuple(f"dirt{i}" for i in range(N_DIRT))
DIRT_R = 0.009
HEAD = np.array([0.075, 0.02, 0.016])  # broom head half sizes: 15 cm wide, 4 cm deep, 3.2 cm high
HANDLE_LEN, HANDLE_R = 0.32, 0.011
GRIP_AT = 0.17  # where the sweeper holds the handle, from the head's centre
PAN_HALF = np.array([0.09, 0.065])  # the pan's floor: 18 x 13 cm
PAN_FLOOR = 0.003
PAN_WALL = 0.022
PAN_HANDLE = 0.09
GAP = 0.32  # from the broom head's centre to the dustpan's centre
SWEEP_END = 0.004  # the head stops this far past the lip

# Randomisation of the base configuration (base frame).
HEAD_X = (0.42, 0.56)
HEAD_Y = (0.10, 0.20)  # the broom in the left half; the dustpan 32 cm to the right of its head
DIRT_X = (-0.045, 0.045)  # relative to the head's centre
DIRT_Y = (-0.16, -0.05)
COLOURS = ((0.55, 0.35, 0.2), (0.3, 0.3, 0.3), (0.45, 0.4, 0.3))


def _box(body: mujoco.MjsBody, name: str, centre, half, rgba, mass: float, **kw) -> None:
    body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=list(centre),
        size=list(half),
        rgba=rgba,
        mass=mass,
        contype=OBJECT_BIT,
        conaffinity=OBJECT_AFFINITY,
        **kw,
    )


@register_task("sweep_to_dustpan")
class SweepToDustpan(Task):
    instruction = "sweep the dirt into the dustpan"
    roles = ("sweeper", "holder")
    graspables = (BROOM, PAN)
    state_bodies = (BROOM, PAN, *DIRT)

    def build(self, spec: mujoco.MjSpec, *, mirrored: bool) -> None:
        # Both tools are chiral about their frame's y axis (the broom's handle points +y, the pan opens
        # towards +y): the reversed configuration builds their mirror images (y -> -y).
        s = -1.0 if mirrored else 1.0
        # the broom's frame: origin under the head's centre on the table, the handle along +y
        broom = spec.worldbody.add_body(name=BROOM, pos=[0.5, 0.15, C.TABLE_TOP_Z])
        broom.add_freejoint(name=f"{BROOM}/free")
        _box(broom, f"{BROOM}/head", (0, 0, HEAD[2]), HEAD, [0.8, 0.65, 0.3, 1.0], 0.08, friction=[0.3, 0.01, 0.001])
        _box(
            broom,
            f"{BROOM}/bristles",
            (0, s * (-HEAD[1] - 0.004), HEAD[2] * 0.8),
            (HEAD[0], 0.004, HEAD[2] * 0.8),
            [0.35, 0.3, 0.2, 1.0],
            0.01,
            friction=[0.3, 0.01, 0.001],
        )
        broom.add_geom(
            name=f"{BROOM}/handle",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[0, s * HEAD[1], HEAD[2] + 0.004, 0, s * (HEAD[1] + HANDLE_LEN), HEAD[2] + 0.004],
            size=[HANDLE_R, 0, 0],
            rgba=[*COLOURS[0], 1.0],
            mass=0.06,
            contype=OBJECT_BIT,
            conaffinity=OBJECT_AFFINITY,
            friction=[1.2, 0.01, 0.001],
        )

        # the dustpan's frame: origin under the floor's centre, the open front towards +y
        pan = spec.worldbody.add_body(name=PAN, pos=[0.5, -0.17, C.TABLE_TOP_Z])
        pan.add_freejoint(name=f"{PAN}/free")
        grey = [0.25, 0.45, 0.7, 1.0]
        px, py = PAN_HALF
        _box(
            pan, f"{PAN}/floor", (0, 0, PAN_FLOOR / 2), (px, py, PAN_FLOOR / 2), grey, 0.12, friction=[0.6, 0.01, 0.001]
        )
        _box(pan, f"{PAN}/back", (0, s * (-py - 0.003), PAN_WALL / 2), (px + 0.006, 0.003, PAN_WALL / 2), grey, 0.03)
        for side in (-1, 1):
            _box(
                pan,
                f"{PAN}/side{side:+d}",
                (side * (px + 0.003), 0, PAN_WALL / 2),
                (0.003, py, PAN_WALL / 2),
                grey,
                0.02,
            )
        _box(
            pan,
            f"{PAN}/handle",
            (0, s * (-py - 0.006 - PAN_HANDLE / 2), PAN_WALL - 0.006),
            (0.012, PAN_HANDLE / 2, 0.006),
            grey,
            0.03,
            friction=[1.2, 0.01, 0.001],
        )

        for name in DIRT:
            d = spec.worldbody.add_body(name=name, pos=[0.5, 0.05, C.TABLE_TOP_Z + DIRT_R])
            d.add_freejoint(name=f"{name}/free")
            d.add_geom(
                name=f"{name}/geom",
                type=mujoco.mjtGeom.mjGEOM_SPHERE,
                size=[DIRT_R, 0, 0],
                rgba=[0.25, 0.2, 0.15, 1.0],
                mass=0.004,
                contype=OBJECT_BIT,
                conaffinity=OBJECT_AFFINITY,
                friction=[0.6, 0.005, 0.002],
                condim=6,
            )

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        head = np.array([rng.uniform(*HEAD_X), rng.uniform(*HEAD_Y), C.TABLE_TOP_Z])
        dirt = []
        while len(dirt) < N_DIRT:  # rejection: pieces at least 2.5 cm apart
            p = head + [rng.uniform(*DIRT_X), rng.uniform(*DIRT_Y), DIRT_R]
            if all(np.linalg.norm(p[:2] - q[:2]) >= 0.025 for q in dirt):
                dirt.append(p)
        return {"head": head, "dirt": np.array(dirt), "colour": int(rng.integers(len(COLOURS)))}

    def place(self, view: SceneView, scene: dict[str, Any]) -> None:
        head = scene["head"]
        view.set_free_pose(BROOM, head, yaw_quat(0.0))
        view.set_free_pose(PAN, head - [0.0, GAP, 0.0], yaw_quat(0.0))
        for name, p in zip(DIRT, scene["dirt"], strict=True):
            view.set_free_pose(name, p, yaw_quat(0.0))
        view.model.geom_rgba[view.model.geom(f"{BROOM}/handle").id, :3] = COLOURS[scene["colour"]]

    def success(self, view: SceneView) -> bool:
        p, r = view.body_pos(PAN), view.body_mat(PAN)
        for name in DIRT:
            local = r.T @ (view.body_pos(name) - p)
            if not (abs(local[0]) <= PAN_HALF[0] and abs(local[1]) <= PAN_HALF[1] and -0.005 <= local[2] <= PAN_WALL):
                return False
        return True

    def expert(self, view: SceneView, scene: dict[str, Any]) -> Iterator[np.ndarray]:
        # rows: (sweeper, holder)
        broom = view.body_pos(BROOM)
        grip_z = broom[2] + HEAD[2] + 0.004  # the handle's axis
        hold_broom = broom + [0.0, GRIP_AT, 0.0]
        hold_broom[2] = grip_z
        fingers_x = top_down(np.pi / 2)  # fingers across the handle (along x)
        pan = view.body_pos(PAN)
        hold_pan = pan + [0.0, -PAN_HALF[1] - 0.006 - PAN_HANDLE / 2 - 0.01, PAN_WALL - 0.006]
        yield np.stack(
            [
                keypose_row(hold_broom + [0, 0, 0.10], fingers_x, True),
                keypose_row(hold_pan + [0, 0, 0.10], fingers_x, True),
            ]
        )
        yield np.stack([keypose_row(hold_broom, fingers_x, True), keypose_row(hold_pan, fingers_x, True)])
        yield np.stack([keypose_row(hold_broom, fingers_x, False), keypose_row(hold_pan, fingers_x, False)])
        # sweep: the head slides to just past the dustpan's lip, in two strokes (the dirt keeps rolling)
        lip = pan[1] + PAN_HALF[1]
        travel = (broom[1] - HEAD[1] - 0.008) - (lip - SWEEP_END)
        held = view.rest_pose(1)
        for frac in (0.55, 1.0):
            yield np.stack([keypose_row(hold_broom - [0.0, frac * travel, 0.0], fingers_x, False), held])
        end = hold_broom - [0.0, travel, 0.0]
        yield np.stack([keypose_row(end + [0.0, 0.08, 0.06], fingers_x, False), held])
