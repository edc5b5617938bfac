"""Handover: one arm picks an item up and hands it to the other arm.

Base configuration: the item starts in the left half of the workspace, so the left arm (role 0,
*giver*) picks it up and the right arm (role 1, *receiver*) takes it over. The two spawn regions
overlap slightly at the centre (|y| < 5 cm), so neither the side nor a fixed arm identity alone decides:
the policy must read where the item is. Reversed: the mirror image.

Success: the item is held by the arm that did not pick it up first, the other gripper has let go, and
the item is at least 15 cm above the table.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import mujoco
import numpy as np

from biroad.sim import constants as C
from biroad.sim.geometry import gripper_rot, top_down, yaw_quat
from biroad.sim.tasks.base import SceneView, Task, keypose_row, register_task
from biroad.sim.tasks.parts import grasp_yaw
from biroad.sim.workcell import OBJECT_AFFINITY, OBJECT_BIT

ITEM = "item"
ITEM_HALF = (0.02, 0.02, 0.07)  # a 4 x 4 x 14 cm bar standing upright

# Randomisation of the base configuration (base frame; the reversed one is its mirror image).
X_RANGE = (0.36, 0.62)
Y_RANGE = (-0.05, 0.38)  # the left half, overlapping the right half by 5 cm at the centre
YAW_RANGE = (-np.pi / 4, np.pi / 4)
COLOURS = ((0.85, 0.15, 0.15), (0.15, 0.55, 0.85), (0.2, 0.7, 0.25), (0.9, 0.75, 0.1), (0.6, 0.3, 0.75))

HANDOVER_POINT = np.array([0.50, 0.0, 1.05])  # where the giver presents the item (its TCP)
LIFT_MIN = 0.15  # m above the table for success


@register_task("handover")
class Handover(Task):
    instruction = "hand the item over to the other arm"
    roles = ("giver", "receiver")
    graspables = (ITEM,)
    state_bodies = (ITEM,)

    def build(self, spec: mujoco.MjSpec, *, mirrored: bool) -> None:
        body = spec.worldbody.add_body(name=ITEM, pos=[0.5, 0.0, C.TABLE_TOP_Z + ITEM_HALF[2]])
        body.add_freejoint(name=f"{ITEM}/free")
        body.add_geom(
            name=f"{ITEM}/geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(ITEM_HALF),
            rgba=[*COLOURS[0], 1.0],
            mass=0.12,
            contype=OBJECT_BIT,
            conaffinity=OBJECT_AFFINITY,
            friction=[1.0, 0.01, 0.001],
        )

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return {
            "pos": np.array([rng.uniform(*X_RANGE), rng.uniform(*Y_RANGE), C.TABLE_TOP_Z + ITEM_HALF[2]]),
            "yaw": float(rng.uniform(*YAW_RANGE)),
            "colour": int(rng.integers(len(COLOURS))),
        }

    def place(self, view: SceneView, scene: dict[str, Any]) -> None:
        view.set_free_pose(ITEM, scene["pos"], yaw_quat(scene["yaw"]))
        view.model.geom_rgba[view.model.geom(f"{ITEM}/geom").id, :3] = COLOURS[scene["colour"]]

    def success(self, view: SceneView) -> bool:
        giver = view.first_grasper(ITEM)
        if giver is None:
            return False
        lifted = view.body_pos(ITEM)[2] >= C.TABLE_TOP_Z + LIFT_MIN
        return view.holders(ITEM) == [1 - giver] and lifted

    def expert(self, view: SceneView, scene: dict[str, Any]) -> Iterator[np.ndarray]:
        giver, receiver = 0, 1
        pos = view.body_pos(ITEM)
        yaw = grasp_yaw(view.body_mat(ITEM))
        grasp_down = top_down(yaw)
        grasp_z = pos[2] + ITEM_HALF[2] - 0.03  # fingers around the top of the bar
        rest = view.rest_pose(receiver, True)
        # the receiver approaches horizontally from its own side (-y), fingers opening along x
        side = gripper_rot(approach=(0.0, 1.0, 0.0), fingers=(1.0, 0.0, 0.0))
        pre_receive = HANDOVER_POINT + np.array([0.0, -0.16, -0.09])

        yield np.stack([keypose_row(pos[:2].tolist() + [grasp_z + 0.12], grasp_down, True), rest])
        yield np.stack([keypose_row([pos[0], pos[1], grasp_z], grasp_down, True), rest])
        yield np.stack([keypose_row([pos[0], pos[1], grasp_z], grasp_down, False), rest])
        present = top_down(0.0)
        yield np.stack([keypose_row(HANDOVER_POINT, present, False), keypose_row(pre_receive, side, True)])
        # the bar hangs below the giver's fingers: take it by its lower half
        held = view.body_pos(ITEM)
        receive = np.array([held[0], held[1], held[2] - 0.035])
        yield np.stack([view.rest_pose(giver), keypose_row(receive, side, True)])
        yield np.stack([view.rest_pose(giver), keypose_row(receive, side, False)])
        yield np.stack([view.rest_pose(giver, True), view.rest_pose(receiver)])
        away_g = view.tcp(giver)[0] + np.array([-0.05, 0.15, 0.08])
        away_r = receive + np.array([0.0, -0.15, 0.05])
        yield np.stack([keypose_row(away_g, present, True), keypose_row(away_r, side, False)])
