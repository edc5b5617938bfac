"""Put bottle in fridge: one arm opens the fridge door, the other puts the bottle inside.

The fridge's door hangs on a vertical hinge on one side. Base configuration: the fridge stands left of
the centre, turned towards the left arm, its hinge on its left side: the left arm (role 0, *opener*)
takes the handle at the door's free edge and swings the door open towards itself (in steps of about
20 degrees along the arc), which clears the right part of the opening; the right arm (role 1,
*placer*) then picks the bottle up from the right half of the table with a side grasp and slides it
onto the fridge's floor. Reversed: the mirror image, hinge on the other side (a mirrored fridge).

Success: the bottle stands inside the fridge and no gripper holds it.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import mujoco
import numpy as np

from biroad.sim import constants as C
from biroad.sim.geometry import gripper_rot, top_down, yaw_quat
from biroad.sim.tasks.base import SceneView, Task, keypose_row, register_task
from biroad.sim.tasks.parts import SideDoor, decor, panel
from biroad.sim.workcell import OBJECT_AFFINITY, OBJECT_BIT

FRIDGE, DOOR, BOTTLE = "fridge", "fridge_door", "bottle"
HINGE = "fridge/hinge"
DEPTH, WIDTH, HEIGHT, WALL = 0.28, 0.32, 0.42, 0.01  # outer size (fridge frame: +x = front normal)
FLOOR = 0.07  # interior floor height
BOTTLE_R, BOTTLE_H = 0.028, 0.16
DOOR_SPEC = SideDoor(front=DEPTH / 2, width=WIDTH, z0=0.0, height=HEIGHT, handle_z=0.25)
OPEN_ANGLES = np.radians([20, 40, 60, 76])  # the opener's keyposes along the arc
APPROACH_PITCH = 0.35  # rad below the horizontal, towards the door

# Randomisation of the base configuration (base frame).
FRIDGE_X = (0.66, 0.74)
FRIDGE_Y = (0.02, 0.14)
FRIDGE_TURN = (-0.15, 0.35)  # rad: > 0 turns the front towards the left arm
BOTTLE_X = (0.40, 0.52)
BOTTLE_Y = (-0.36, -0.18)
COLOURS = ((0.92, 0.92, 0.95), (0.75, 0.85, 0.9), (0.9, 0.85, 0.75))
BOTTLE_COLOURS = ((0.1, 0.55, 0.25), (0.15, 0.35, 0.8), (0.8, 0.45, 0.1))


@register_task("put_bottle_in_fridge")
class PutBottleInFridge(Task):
    instruction = "put the bottle in the fridge"
    roles = ("opener", "placer")
    graspables = (DOOR, BOTTLE)
    state_bodies = (FRIDGE, DOOR, BOTTLE)
    state_joints = (HINGE,)

    def build(self, spec: mujoco.MjSpec, *, mirrored: bool) -> None:
        white = [*COLOURS[0], 1.0]
        fridge = spec.worldbody.add_body(name=FRIDGE, mocap=True, pos=[0.7, 0.1, C.TABLE_TOP_Z])
        d, w, h, t = DEPTH / 2, WIDTH / 2, HEIGHT, WALL / 2
        panel(fridge, "fridge/base", (0, 0, FLOOR / 2), (d, w, FLOOR / 2), white)
        panel(fridge, "fridge/top", (0, 0, h - t), (d, w, t), white)
        panel(fridge, "fridge/back", (-d + t, 0, h / 2), (t, w, h / 2), white)
        for side in (-1, 1):
            panel(fridge, f"fridge/side{side:+d}", (0, side * (w - t), h / 2), (d, t, h / 2), white)
        DOOR_SPEC.build(fridge, name=DOOR, joint=HINGE, prefix="fridge", mirrored=mirrored, rgba=white)
        spec.add_exclude(bodyname1="world", bodyname2=FRIDGE)

        bottle = spec.worldbody.add_body(name=BOTTLE, pos=[0.4, -0.25, C.TABLE_TOP_Z + BOTTLE_H / 2])
        bottle.add_freejoint(name=f"{BOTTLE}/free")
        bottle.add_geom(
            name=f"{BOTTLE}/geom",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[BOTTLE_R, BOTTLE_H / 2, 0],
            rgba=[*BOTTLE_COLOURS[0], 1.0],
            mass=0.3,
            contype=OBJECT_BIT,
            conaffinity=OBJECT_AFFINITY,
            friction=[1.0, 0.01, 0.001],
        )
        decor(
            bottle, mujoco.mjtGeom.mjGEOM_CYLINDER, [0.012, 0.02, 0], [0, 0, BOTTLE_H / 2 + 0.02], [0.9, 0.9, 0.9, 1.0]
        )

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return {
            "fridge_pos": np.array([rng.uniform(*FRIDGE_X), rng.uniform(*FRIDGE_Y), C.TABLE_TOP_Z]),
            "fridge_turn": float(rng.uniform(*FRIDGE_TURN)),
            "bottle_pos": np.array([rng.uniform(*BOTTLE_X), rng.uniform(*BOTTLE_Y), C.TABLE_TOP_Z + BOTTLE_H / 2]),
            "colour": int(rng.integers(len(COLOURS))),
            "bottle_colour": int(rng.integers(len(BOTTLE_COLOURS))),
        }

    def place(self, view: SceneView, scene: dict[str, Any]) -> None:
        view.set_mocap_pose(FRIDGE, scene["fridge_pos"], yaw_quat(np.pi - scene["fridge_turn"]))
        view.set_joint_qpos(HINGE, 0.0)
        view.set_free_pose(BOTTLE, scene["bottle_pos"], np.array([0.0, 0.0, 0.0, 1.0]))
        m = view.model
        for g in range(m.ngeom):
            if m.geom(g).name.startswith("fridge/") and "handle" not in m.geom(g).name:
                m.geom_rgba[g, :3] = COLOURS[scene["colour"]]
        m.geom_rgba[m.geom(f"{BOTTLE}/geom").id, :3] = BOTTLE_COLOURS[scene["bottle_colour"]]

    def _local(self, view: SceneView, p: np.ndarray) -> np.ndarray:
        return view.body_mat(FRIDGE).T @ (p - view.body_pos(FRIDGE))

    def success(self, view: SceneView) -> bool:
        if view.holders(BOTTLE):
            return False
        local = self._local(view, view.body_pos(BOTTLE))
        inside = abs(local[0]) <= DEPTH / 2 - WALL and abs(local[1]) <= WIDTH / 2 - WALL
        standing = FLOOR - 0.01 <= local[2] - BOTTLE_H / 2 <= FLOOR + 0.03
        return bool(inside and standing)

    def expert(self, view: SceneView, scene: dict[str, Any]) -> Iterator[np.ndarray]:
        # rows of every keypose: (opener, placer)
        f_pos, f_rot = view.body_pos(FRIDGE), view.body_mat(FRIDGE)
        n = f_rot[:, 0]  # the front normal

        def handle_pose(angle: float) -> tuple[np.ndarray, np.ndarray]:
            return DOOR_SPEC.handle_grip(f_pos, f_rot, angle, APPROACH_PITCH)

        # the placer's side grasp: pointing into the fridge, fingers horizontal
        into = -n
        side_grip = gripper_rot(approach=into, fingers=np.cross((0.0, 0.0, 1.0), into))
        bottle = view.body_pos(BOTTLE)
        grasp_b = bottle + [0.0, 0.0, 0.01]
        pre_b = grasp_b - 0.10 * into

        # the placer waits out of the way, on its own side, while the door swings open
        p0, g0 = handle_pose(0.0)
        wait = keypose_row([0.40, -0.50, 1.10], top_down(0.0), True)
        yield np.stack([keypose_row(p0 - 0.10 * g0[:, 2], g0, True), wait])
        yield np.stack([keypose_row(p0, g0, True), wait])
        yield np.stack([keypose_row(p0, g0, False), wait])
        for angle in OPEN_ANGLES:
            p, g = handle_pose(float(angle))
            yield np.stack([keypose_row(p, g, False), wait])
        # the opener lets go and slides its open fingers up off the handle; the placer takes the bottle
        up = p + [0.0, 0.0, 0.09]
        yield np.stack([keypose_row(p, g, True), keypose_row(pre_b, side_grip, True)])
        yield np.stack([keypose_row(up, g, True), keypose_row(grasp_b, side_grip, True)])
        yield np.stack([keypose_row(up, g, True), keypose_row(grasp_b, side_grip, False)])
        spot = f_pos + f_rot @ np.array([-0.01, 0.045, FLOOR + BOTTLE_H / 2 + 0.012])  # the clear side
        front = spot + (DEPTH / 2 + 0.13) * n
        yield np.stack([keypose_row(up, g, True), keypose_row(front, side_grip, False)])
        yield np.stack([keypose_row(up, g, True), keypose_row(spot, side_grip, False)])
        yield np.stack([keypose_row(up, g, True), keypose_row(spot, side_grip, True)])
        yield np.stack([keypose_row(up, g, True), keypose_row(front, side_grip, True)])
