"""Pick up plate: one arm presses the plate's edge so the far edge tips up; the other grasps and lifts it.

A flat plate lying on its foot ring cannot be grasped: there is no room for a finger under its rim.
Pressing the rim on one side tips the plate about its foot, and the opposite rim rises about 3 cm, which
lets the other gripper take the raised edge between its fingers.

Base configuration: the plate lies left of the centre; the left arm (role 0, *presser*) presses its
left rim, the right arm (role 1, *lifter*) takes the raised right rim. The plate's region overlaps the
centre slightly. Reversed: the mirror image.

Success: the plate is held by a gripper at least 10 cm above the table.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import mujoco
import numpy as np

from biroad.sim import constants as C
from biroad.sim.geometry import gripper_rot, top_down, yaw_quat
from biroad.sim.tasks.base import SceneView, Task, keypose_row, register_task
from biroad.sim.tasks.parts import decor
from biroad.sim.workcell import OBJECT_AFFINITY, OBJECT_BIT

PLATE = "plate"
RADIUS = 0.11  # plate radius
THICK = 0.010  # plate thickness
FOOT_R, FOOT_H = 0.05, 0.012  # foot ring (a solid disc here) radius and height
PRESS_R = 0.085  # where the presser pushes, from the centre
LIFT_MIN = 0.10  # m above the table for success
GRASP_PITCH = np.pi / 4  # the lifter comes in 45 degrees below the horizontal

# Randomisation of the base configuration (base frame).
X_RANGE = (0.40, 0.58)
Y_RANGE = (-0.04, 0.16)  # left of the centre, overlapping the right side by 4 cm
YAW_RANGE = (-np.pi, np.pi)  # the plate is round; its yaw turns the rim pattern only
COLOURS = ((0.95, 0.95, 0.92), (0.75, 0.85, 0.95), (0.95, 0.85, 0.7))


@register_task("pick_up_plate")
class PickUpPlate(Task):
    instruction = "pick up the plate"
    roles = ("presser", "lifter")
    graspables = (PLATE,)
    state_bodies = (PLATE,)

    def build(self, spec: mujoco.MjSpec, *, mirrored: bool) -> None:
        body = spec.worldbody.add_body(name=PLATE, pos=[0.5, 0.0, C.TABLE_TOP_Z])
        body.add_freejoint(name=f"{PLATE}/free")
        col = {"contype": OBJECT_BIT, "conaffinity": OBJECT_AFFINITY, "friction": [1.0, 0.01, 0.001]}
        body.add_geom(
            name=f"{PLATE}/foot",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[FOOT_R, FOOT_H / 2, 0],
            pos=[0, 0, FOOT_H / 2],
            rgba=[0.8, 0.8, 0.78, 1.0],
            mass=0.08,
            **col,
        )
        body.add_geom(
            name=f"{PLATE}/disc",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[RADIUS, THICK / 2, 0],
            pos=[0, 0, FOOT_H + THICK / 2],
            rgba=[*COLOURS[0], 1.0],
            mass=0.25,
            **col,
        )
        # a painted rim (visual only) so the plate reads as a plate in the images
        for k in range(16):
            a = 2 * np.pi * k / 16
            decor(
                body,
                mujoco.mjtGeom.mjGEOM_BOX,
                [0.004, 0.021, 0.0008],
                [0.093 * np.cos(a), 0.093 * np.sin(a), FOOT_H + THICK + 0.0008],
                [0.3, 0.45, 0.7, 1.0],
                quat=[np.cos(a / 2), 0, 0, np.sin(a / 2)],
            )

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return {
            "pos": np.array([rng.uniform(*X_RANGE), rng.uniform(*Y_RANGE), C.TABLE_TOP_Z]),
            "yaw": float(rng.uniform(*YAW_RANGE)),
            "colour": int(rng.integers(len(COLOURS))),
        }

    def place(self, view: SceneView, scene: dict[str, Any]) -> None:
        view.set_free_pose(PLATE, scene["pos"], yaw_quat(scene["yaw"]))
        view.model.geom_rgba[view.model.geom(f"{PLATE}/disc").id, :3] = COLOURS[scene["colour"]]

    def success(self, view: SceneView) -> bool:
        return bool(view.holders(PLATE)) and view.body_pos(PLATE)[2] >= C.TABLE_TOP_Z + LIFT_MIN

    def expert(self, view: SceneView, scene: dict[str, Any]) -> Iterator[np.ndarray]:
        presser, lifter = 0, 1
        centre = view.body_pos(PLATE)
        top = centre[2] + FOOT_H + THICK
        press = np.array([centre[0], centre[1] + PRESS_R, top])
        # pushing 2 mm deeper than the tilt needs: the near rim then rests on the table
        depth = (PRESS_R - FOOT_R) * (FOOT_H / (RADIUS - FOOT_R)) + 0.002
        down = top_down(np.pi / 2)  # fingers closed, their pads side by side along the rim
        rest = view.rest_pose(lifter, True)
        yield np.stack([keypose_row(press + [0, 0, 0.08], down, False), rest])
        yield np.stack([keypose_row(press - [0, 0, depth], down, False), rest])

        # the raised rim, read from the tipped plate: the point of the disc's edge furthest towards -y
        rot = view.body_mat(PLATE)
        plate = view.body_pos(PLATE)
        edge_dir = np.array([0.0, -1.0, 0.0])
        edge_dir -= np.dot(edge_dir, rot[:, 2]) * rot[:, 2]  # in the plate's plane
        edge_dir /= np.linalg.norm(edge_dir)
        rim = plate + rot[:, 2] * (FOOT_H + THICK / 2) + (RADIUS - 0.012) * edge_dir
        approach = np.array([0.0, np.cos(GRASP_PITCH), -np.sin(GRASP_PITCH)])
        grasp = gripper_rot(approach=approach, fingers=(0.0, np.sin(GRASP_PITCH), np.cos(GRASP_PITCH)))
        hold = view.rest_pose(presser)
        yield np.stack([hold, keypose_row(rim - 0.10 * approach, grasp, True)])
        yield np.stack([hold, keypose_row(rim, grasp, True)])
        yield np.stack([hold, keypose_row(rim, grasp, False)])
        yield np.stack([keypose_row(press + [0, 0, 0.10], down, False), keypose_row(rim, grasp, False)])
        yield np.stack([view.rest_pose(presser), keypose_row(rim + [0.0, -0.05, 0.22], grasp, False)])
