"""Lift laptop: one arm pushes the closed laptop into a graspable pose, the other grasps and lifts it.

The laptop lies flat on a low stand, too thin and too wide to grasp. Pushing it sideways makes it
overhang the stand's edge by about 7 cm; the overhang leaves room for a finger under it, and the other
arm takes the edge between its fingers (coming in 45 degrees from above) and lifts.

Base configuration: the stand is in the left half (overlapping the centre slightly, as in handover);
the left arm (role 0, *pusher*) pushes the laptop to the right, the right arm (role 1, *lifter*)
takes the overhanging edge. Reversed: the mirror image.

Success: the laptop is held by a gripper at least 10 cm above the table.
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

LAPTOP, STAND = "laptop", "laptop_stand"
HALF = np.array([0.14, 0.10, 0.012])  # closed laptop: 28 x 20 x 2.4 cm
STAND_HALF = np.array([0.16, 0.12, 0.02])  # the stand: 4 cm high
PUSH = 0.085  # how far the pusher slides the laptop (overhang about 6.5 cm)
GRASP_PITCH = np.pi / 4
LIFT_MIN = 0.10

# Randomisation of the base configuration (base frame).
X_RANGE = (0.40, 0.56)
Y_RANGE = (0.0, 0.20)  # stand centre: the left half (its right edge reaches past the centre)
YAW_RANGE = (-0.2, 0.2)
COLOURS = ((0.25, 0.25, 0.28), (0.7, 0.7, 0.72), (0.15, 0.2, 0.35))


@register_task("lift_laptop")
class LiftLaptop(Task):
    instruction = "pick up the laptop"
    roles = ("pusher", "lifter")
    graspables = (LAPTOP,)
    state_bodies = (STAND, LAPTOP)

    def build(self, spec: mujoco.MjSpec, *, mirrored: bool) -> None:
        col = {"contype": OBJECT_BIT, "conaffinity": OBJECT_AFFINITY}
        stand = spec.worldbody.add_body(name=STAND, mocap=True, pos=[0.5, 0.1, C.TABLE_TOP_Z])
        stand.add_geom(
            name=f"{STAND}/geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(STAND_HALF),
            pos=[0, 0, STAND_HALF[2]],
            rgba=[0.55, 0.42, 0.3, 1.0],
            friction=[0.4, 0.01, 0.001],
            **col,
        )
        spec.add_exclude(bodyname1="world", bodyname2=STAND)
        body = spec.worldbody.add_body(name=LAPTOP, pos=[0.5, 0.1, C.TABLE_TOP_Z + 2 * STAND_HALF[2] + HALF[2]])
        body.add_freejoint(name=f"{LAPTOP}/free")
        body.add_geom(
            name=f"{LAPTOP}/geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(HALF),
            rgba=[*COLOURS[0], 1.0],
            mass=0.5,
            friction=[0.4, 0.01, 0.001],
            **col,
        )
        # the lid's seam and a trackpad, painted on (visual only)
        decor(
            body,
            mujoco.mjtGeom.mjGEOM_BOX,
            [HALF[0] - 0.005, HALF[1] - 0.005, 0.0005],
            [0, 0, 0.002],
            [0.5, 0.5, 0.55, 1.0],
        )
        decor(body, mujoco.mjtGeom.mjGEOM_BOX, [0.03, 0.04, 0.0006], [0.06, 0, HALF[2]], [0.85, 0.85, 0.9, 1.0])

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return {
            "pos": np.array([rng.uniform(*X_RANGE), rng.uniform(*Y_RANGE), C.TABLE_TOP_Z]),
            "yaw": float(rng.uniform(*YAW_RANGE)),
            "colour": int(rng.integers(len(COLOURS))),
        }

    def place(self, view: SceneView, scene: dict[str, Any]) -> None:
        q = yaw_quat(scene["yaw"])
        view.set_mocap_pose(STAND, scene["pos"], q)
        view.set_free_pose(LAPTOP, scene["pos"] + [0, 0, 2 * STAND_HALF[2] + HALF[2] + 0.001], q)
        view.model.geom_rgba[view.model.geom(f"{LAPTOP}/geom").id, :3] = COLOURS[scene["colour"]]

    def success(self, view: SceneView) -> bool:
        return bool(view.holders(LAPTOP)) and view.body_pos(LAPTOP)[2] >= C.TABLE_TOP_Z + LIFT_MIN

    def expert(self, view: SceneView, scene: dict[str, Any]) -> Iterator[np.ndarray]:
        pusher, lifter = 0, 1
        pos, rot = view.body_pos(LAPTOP), view.body_mat(LAPTOP)
        side = rot[:, 1]  # the laptop's +y axis (towards the pusher)
        mid_z = pos[2]
        # pusher: closed gripper just beyond the laptop's far edge, fingertips at its mid height
        start = pos + (HALF[1] + 0.022) * side
        start[2] = mid_z + 0.004
        push = top_down(float(np.arctan2(side[1], side[0])))  # pads face the laptop's edge
        rest = view.rest_pose(lifter, True)
        yield np.stack([keypose_row(start + [0, 0, 0.08], push, False), rest])
        yield np.stack([keypose_row(start, push, False), rest])
        yield np.stack([keypose_row(start - PUSH * side, push, False), rest])

        # lifter: the overhanging edge, read from the laptop's pose after the push
        pos, rot = view.body_pos(LAPTOP), view.body_mat(LAPTOP)
        side = rot[:, 1]
        edge = pos - (HALF[1] - 0.012) * side
        inward = np.array([side[0], side[1], 0.0]) / np.linalg.norm(side[:2])
        approach = np.cos(GRASP_PITCH) * inward + np.array([0.0, 0.0, -np.sin(GRASP_PITCH)])
        fingers = np.sin(GRASP_PITCH) * inward + np.array([0.0, 0.0, np.cos(GRASP_PITCH)])
        grasp = gripper_rot(approach=approach, fingers=fingers)
        hold = view.rest_pose(pusher)
        yield np.stack([hold, keypose_row(edge - 0.10 * approach, grasp, True)])
        yield np.stack([hold, keypose_row(edge, grasp, True)])
        yield np.stack([hold, keypose_row(edge, grasp, False)])
        away = view.tcp(pusher)[0] + [0.0, 0.0, 0.10]
        yield np.stack(
            [keypose_row(away, push, False), keypose_row(edge + [0.0, 0.0, 0.20] - 0.05 * inward, grasp, False)]
        )
