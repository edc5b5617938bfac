"""Take shoes out of box: one arm opens the hinged lid of a shoebox, the other takes both shoes out.

The lid hangs on a hinge along one long side of the box and has a grip ridge on the opposite edge. Base
configuration: the box stands left of the centre with its hinge on its left side; the left arm (role 0,
*opener*) takes the ridge and swings the lid up and over towards itself (it falls open against its stop
once past upright); the right arm (role 1, *taker*) lifts the two shoes out one by one and puts them
down on the table to the right of the box. Reversed: the mirror image (a mirrored box).

Success: both shoes lie on the table outside the box and no gripper holds them.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import mujoco
import numpy as np

from biroad.sim import constants as C
from biroad.sim.geometry import rot_x, top_down, yaw_quat
from biroad.sim.tasks.base import SceneView, Task, keypose_row, register_task
from biroad.sim.tasks.handover import _grasp_yaw
from biroad.sim.tasks.parts import decor, panel
from biroad.sim.workcell import OBJECT_AFFINITY, OBJECT_BIT

BOX, LID = "shoebox", "shoebox_lid"
SHOES = ("shoe_a", "shoe_b")
HINGE = "shoebox/hinge"
LEN, WID, HGT, WALL = 0.34, 0.22, 0.07, 0.01  # box frame: x along the long side, hinge along +y (base: -y)
LID_T = 0.008
RIDGE = (0.03, 0.003, 0.012)  # half sizes of the grip ridge standing on the lid's free edge
SHOE = np.array([0.07, 0.025, 0.022])  # shoe half sizes: 14 x 5 x 4.4 cm
SHOE_Y = 0.04  # shoes lie at box y = -+0.04
OPEN_ANGLES = np.radians([30, 60, 90, 104])

# Randomisation of the base configuration (base frame).
BOX_X = (0.46, 0.56)
BOX_Y = (0.02, 0.12)
BOX_YAW = (-np.pi / 10, np.pi / 10)
COLOURS = ((0.85, 0.55, 0.2), (0.3, 0.45, 0.75), (0.75, 0.75, 0.7))
SHOE_COLOURS = ((0.15, 0.15, 0.15), (0.55, 0.3, 0.15), (0.8, 0.8, 0.85))


@register_task("take_shoes_out_of_box")
class TakeShoesOutOfBox(Task):
    instruction = "take the shoes out of the box"
    roles = ("opener", "taker")
    graspables = (LID, *SHOES)
    state_bodies = (BOX, LID, *SHOES)
    state_joints = (HINGE,)
    expert_version = 2  # 2: a grasp or a release is the keypose that reaches the place (16 keyposes, not 22)
    # 3 (a mat under the drop spots) and 4 (the spots 6 cm from the box) were measured worse and withdrawn
    # (README, "where the shoebox fails"): a next expert is version 5

    def build(self, spec: mujoco.MjSpec, *, mirrored: bool) -> None:
        # The base box has its hinge at local +y; the mirrored box at -y (the hinge side decides the roles).
        s = -1.0 if mirrored else 1.0
        card = [*COLOURS[0], 1.0]
        box = spec.worldbody.add_body(name=BOX, mocap=True, pos=[0.5, 0.06, C.TABLE_TOP_Z])
        lx, wy, t = LEN / 2, WID / 2, WALL / 2
        panel(box, "shoebox/floor", (0, 0, t), (lx, wy, t), card)
        for side in (-1, 1):
            panel(box, f"shoebox/end{side:+d}", (side * (lx - t), 0, HGT / 2), (t, wy, HGT / 2), card)
            panel(box, f"shoebox/side{side:+d}", (0, side * (wy - t), HGT / 2), (lx, t, HGT / 2), card)
        spec.add_exclude(bodyname1="world", bodyname2=BOX)
        # the lid: its frame on the hinge line (the top of the +y wall), the panel spanning towards -y
        lid = box.add_body(name=LID, pos=[0, s * wy, HGT])
        lid.mass = 0.15
        lid.inertia = [0.002, 0.002, 0.002]
        lid.ipos = [0, -s * wy, LID_T / 2]
        lid.explicitinertial = True
        lid.add_joint(
            name=HINGE,
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[-s, 0, 0],
            range=[0.0, 2.0],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            damping=0.05,
            armature=0.005,
        )
        panel(lid, "shoebox/lid", (0, -s * wy, LID_T / 2), (lx + 0.004, wy, LID_T / 2), [0.9, 0.65, 0.3, 1.0])
        panel(
            lid,
            "shoebox/ridge",
            (0, -s * (WID - 0.012), LID_T + RIDGE[2]),
            RIDGE,
            [0.5, 0.3, 0.15, 1.0],
            friction=(1.5, 0.01, 0.001),
        )
        for i, name in enumerate(SHOES):
            shoe = spec.worldbody.add_body(name=name, pos=[0.5, 0.06 + (2 * i - 1) * SHOE_Y, C.TABLE_TOP_Z + 0.04])
            shoe.add_freejoint(name=f"{name}/free")
            shoe.add_geom(
                name=f"{name}/geom",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=list(SHOE),
                rgba=[*SHOE_COLOURS[0], 1.0],
                mass=0.2,
                contype=OBJECT_BIT,
                conaffinity=OBJECT_AFFINITY,
                friction=[1.0, 0.01, 0.001],
            )
            decor(
                shoe,
                mujoco.mjtGeom.mjGEOM_BOX,
                [0.02, SHOE[1] * 0.9, 0.012],
                [-SHOE[0] + 0.02, 0, SHOE[2] + 0.012],
                [0.9, 0.9, 0.9, 1.0],
            )

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return {
            "pos": np.array([rng.uniform(*BOX_X), rng.uniform(*BOX_Y), C.TABLE_TOP_Z]),
            "yaw": float(rng.uniform(*BOX_YAW)),
            "shoe_x": rng.uniform(-0.05, 0.05, size=2),  # along the box
            "colour": int(rng.integers(len(COLOURS))),
            "shoe_colour": int(rng.integers(len(SHOE_COLOURS))),
        }

    def place(self, view: SceneView, scene: dict[str, Any]) -> None:
        q = yaw_quat(scene["yaw"])
        view.set_mocap_pose(BOX, scene["pos"], q)
        view.set_joint_qpos(HINGE, 0.0)
        c, s = np.cos(scene["yaw"]), np.sin(scene["yaw"])
        for i, name in enumerate(SHOES):
            local = np.array([scene["shoe_x"][i], (2 * i - 1) * SHOE_Y])
            xy = scene["pos"][:2] + [c * local[0] - s * local[1], s * local[0] + c * local[1]]
            view.set_free_pose(name, np.array([xy[0], xy[1], C.TABLE_TOP_Z + WALL + SHOE[2] + 0.001]), q)
            view.model.geom_rgba[view.model.geom(f"{name}/geom").id, :3] = SHOE_COLOURS[scene["shoe_colour"]]
        m = view.model
        for g in range(m.ngeom):
            if m.geom(g).name.startswith("shoebox/") and m.geom(g).name not in ("shoebox/lid", "shoebox/ridge"):
                m.geom_rgba[g, :3] = COLOURS[scene["colour"]]

    def _local(self, view: SceneView, p: np.ndarray) -> np.ndarray:
        return view.body_mat(BOX).T @ (p - view.body_pos(BOX))

    def success(self, view: SceneView) -> bool:
        for name in SHOES:
            if view.holders(name):
                return False
            local = self._local(view, view.body_pos(name))
            outside = abs(local[0]) > LEN / 2 + 0.01 or abs(local[1]) > WID / 2 + 0.01
            if not (outside and local[2] < SHOE[2] + 0.02):
                return False
        return True

    def expert(self, view: SceneView, scene: dict[str, Any]) -> Iterator[np.ndarray]:
        # rows: (opener, taker)
        b_pos, b_rot = view.body_pos(BOX), view.body_mat(BOX)
        hinge = b_pos + b_rot @ np.array([0.0, WID / 2, HGT])
        ridge = np.array([0.0, -(WID - 0.012), LID_T + RIDGE[2]])  # lid frame, from the hinge
        yaw = _grasp_yaw(b_rot)
        pinch = top_down(yaw + np.pi / 2)  # fingers across the ridge (along the box's y)

        def tab_grip(angle: float) -> tuple[np.ndarray, np.ndarray]:
            # the lid turns about the box's x axis: base frame, the free edge rises over towards +y
            turn = b_rot @ rot_x(-angle) @ b_rot.T
            return hinge + b_rot @ rot_x(-angle) @ ridge, turn @ pinch

        # A keypose's gripper command acts once the arm is there (``biroad.sim.executor``), so a grasp or a
        # release is the keypose that reaches the place, as RLBench's keyposes are: 16 keyposes, leaving 9 of
        # the evaluation's 25 for a policy's retries.
        home = view.rest_pose(1, True)
        p0, g0 = tab_grip(0.0)
        yield np.stack([keypose_row(p0 + [0.0, 0.0, 0.10], g0, True), home])
        yield np.stack([keypose_row(p0, g0, False), home])  # to the ridge, and close
        for angle in OPEN_ANGLES:
            p, g = tab_grip(float(angle))
            # at the last angle, let go: the lid falls open against its stop
            yield np.stack([keypose_row(p, g, angle == OPEN_ANGLES[-1]), home])
        park = keypose_row([0.40, 0.50, 1.10], top_down(0.0), True)

        down = top_down(yaw + np.pi / 2)  # fingers across the shoe
        drops = [
            b_pos + b_rot @ np.array([0.07, -(WID / 2 + 0.11), 0.0]),
            b_pos + b_rot @ np.array([-0.09, -(WID / 2 + 0.11), 0.0]),
        ]
        # the shoe nearer the taker first
        for name, drop in zip(sorted(SHOES, key=lambda n: self._local(view, view.body_pos(n))[1]), drops, strict=True):
            shoe = view.body_pos(name)
            grasp = shoe + [0.0, 0.0, SHOE[2] - 0.015]
            above = grasp + [0.0, 0.0, 0.10]
            yield np.stack([park, keypose_row(above, down, True)])
            yield np.stack([park, keypose_row(grasp, down, False)])  # down to the shoe, and close
            yield np.stack([park, keypose_row(above, down, False)])
            low = drop + [0.0, 0.0, SHOE[2] + 0.015 + (SHOE[2] - 0.015)]
            yield np.stack([park, keypose_row(low + [0.0, 0.0, 0.08], down, False)])  # over the spot, then down
            yield np.stack([park, keypose_row(low, down, True)])  # and let go
