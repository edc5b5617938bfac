"""Take shoes out of box: one arm opens the hinged lid of a shoebox, the other takes both shoes out.

The lid hangs on a hinge along one long side of the box and has a grip ridge on the opposite edge. Base
configuration: the box stands left of the centre with its hinge on its left side; the left arm (role 0,
*opener*) takes the ridge and swings the lid up and over towards itself (it falls open against its stop
once past upright); the right arm (role 1, *taker*) lifts the two shoes out one by one and puts them
down side by side in a low tray on the table to the right of the box. Reversed: the mirror image (a mirrored
box; the tray is symmetric). The tray's pose varies relative to the box's (a few cm and degrees), so where the
shoes go is read from the tray, not from the box. The shoes lie across the box and go down across the tray, so
the taker's fingers close across a shoe (5 cm) and its hand, spread along the hinge, stays clear of the open lid.

Success: both shoes lie outside the box, down (on the table or in the tray), and no gripper holds them.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import mujoco
import numpy as np

from biroad.sim import constants as C
from biroad.sim.geometry import rot_x, top_down, yaw_quat
from biroad.sim.tasks.base import SceneView, Task, keypose_row, register_task
from biroad.sim.tasks.parts import decor, grasp_yaw, panel
from biroad.sim.workcell import OBJECT_AFFINITY, OBJECT_BIT

BOX, LID, TRAY = "shoebox", "shoebox_lid", "shoe_tray"
SHOES = ("shoe_a", "shoe_b")
HINGE = "shoebox/hinge"
LEN, WID, HGT, WALL = 0.34, 0.22, 0.07, 0.01  # box frame: x along the long side, hinge along +y (base: -y)
LID_T = 0.008
RIDGE = (0.03, 0.003, 0.012)  # half sizes of the grip ridge standing on the lid's free edge
GRIP_RISE = 0.005  # the opener grips the ridge this far above its centre
SHOE = np.array([0.07, 0.025, 0.022])  # shoe half sizes: 14 x 5 x 4.4 cm (x along the shoe)
SHOE_X = 0.07  # the shoes lie across the box at box x = -+0.07
SHOE_JITTER = (0.02, 0.015)  # each shoe's shift along the box and across it
OPEN_ANGLES = np.radians([30, 60, 90, 104])
# the tray: half sizes of its floor (x along the box), its rim's height and thickness; the shoes go down at
# tray x = +-SPOT_X (tray frame, origin at the floor's bottom centre)
TRAY_HALF = np.array([0.17, 0.09, 0.004])  # the shoes lie across it, as in the box
RIM_H, RIM_T = 0.02, 0.006
SPOT_X = 0.08

# Randomisation of the base configuration (base frame).
BOX_X = (0.46, 0.56)
BOX_Y = (0.02, 0.12)
BOX_YAW = (-np.pi / 10, np.pi / 10)
COLOURS = ((0.85, 0.55, 0.2), (0.3, 0.45, 0.75), (0.75, 0.75, 0.7))
TRAY_COLOURS = ((0.2, 0.6, 0.35), (0.6, 0.25, 0.5), (0.25, 0.55, 0.6))
# the tray relative to the box (box frame): along the box, its gap to the box's wall, its yaw
TRAY_DX = (-0.03, 0.03)
TRAY_GAP = (0.02, 0.05)
TRAY_YAW = (-0.15, 0.15)
SHOE_COLOURS = ((0.15, 0.15, 0.15), (0.55, 0.3, 0.15), (0.8, 0.8, 0.85))


def _box_xy(scene: dict[str, Any], x: float, y: float) -> np.ndarray:
    """The base-frame xy of the point at (x, y) in the frame of the scene's box."""
    c, s = np.cos(scene["yaw"]), np.sin(scene["yaw"])
    return scene["pos"][:2] + [c * x - s * y, s * x + c * y]


@register_task("take_shoes_out_of_box")
class TakeShoesOutOfBox(Task):
    instruction = "take the shoes out of the box"
    roles = ("opener", "taker")
    graspables = (LID, *SHOES)
    state_bodies = (BOX, LID, TRAY, *SHOES)
    state_joints = (HINGE,)
    # what each version changed: docs/sim.md, "Shoebox expert versions"
    expert_version = 7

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
        # the tray (symmetric, so the same in both configurations): a floor and four low rims
        tray = spec.worldbody.add_body(name=TRAY, mocap=True, pos=[0.5, -0.2, C.TABLE_TOP_Z])
        tint = [*TRAY_COLOURS[0], 1.0]
        tx, ty, tz = TRAY_HALF
        panel(tray, "shoe_tray/floor", (0, 0, tz), TRAY_HALF, tint)
        rz, rh = 2 * tz + RIM_H / 2, RIM_H / 2  # the rims stand on the floor
        for side in (-1, 1):
            panel(tray, f"shoe_tray/end{side:+d}", (side * (tx - RIM_T / 2), 0, rz), (RIM_T / 2, ty, rh), tint)
            panel(tray, f"shoe_tray/side{side:+d}", (0, side * (ty - RIM_T / 2), rz), (tx, RIM_T / 2, rh), tint)
        spec.add_exclude(bodyname1="world", bodyname2=TRAY)
        for i, name in enumerate(SHOES):
            shoe = spec.worldbody.add_body(name=name, pos=[0.5 + (2 * i - 1) * SHOE_X, 0.06, C.TABLE_TOP_Z + 0.04])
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
            "shoe_x": rng.uniform(-SHOE_JITTER[0], SHOE_JITTER[0], size=2),  # along the box
            "colour": int(rng.integers(len(COLOURS))),
            "shoe_colour": int(rng.integers(len(SHOE_COLOURS))),
            # drawn after the box's and the shoes' (version 5), which stay as before for each seed
            "tray_dx": float(rng.uniform(*TRAY_DX)),
            "tray_gap": float(rng.uniform(*TRAY_GAP)),
            "tray_yaw": float(rng.uniform(*TRAY_YAW)),
            "tray_colour": int(rng.integers(len(TRAY_COLOURS))),
            # drawn last (version 7), so the box, the tray and the colours stay as before for each seed
            "shoe_y": rng.uniform(-SHOE_JITTER[1], SHOE_JITTER[1], size=2),  # across the box
        }

    def place(self, view: SceneView, scene: dict[str, Any]) -> None:
        view.set_mocap_pose(BOX, scene["pos"], yaw_quat(scene["yaw"]))
        view.set_joint_qpos(HINGE, 0.0)
        across = yaw_quat(scene["yaw"] + np.pi / 2)  # a shoe's length along the box's y
        for i, name in enumerate(SHOES):
            xy = _box_xy(scene, (2 * i - 1) * SHOE_X + scene["shoe_x"][i], scene["shoe_y"][i])
            view.set_free_pose(name, np.array([xy[0], xy[1], C.TABLE_TOP_Z + WALL + SHOE[2] + 0.001]), across)
            view.model.geom_rgba[view.model.geom(f"{name}/geom").id, :3] = SHOE_COLOURS[scene["shoe_colour"]]
        # beside the box's -y wall: the floor's bottom centre on the table
        t_xy = _box_xy(scene, scene["tray_dx"], -(WID / 2 + scene["tray_gap"] + TRAY_HALF[1]))
        view.set_mocap_pose(TRAY, np.array([*t_xy, C.TABLE_TOP_Z]), yaw_quat(scene["yaw"] + scene["tray_yaw"]))
        m = view.model
        for g in range(m.ngeom):
            if m.geom(g).name.startswith("shoebox/") and m.geom(g).name not in ("shoebox/lid", "shoebox/ridge"):
                m.geom_rgba[g, :3] = COLOURS[scene["colour"]]
            elif m.geom(g).name.startswith("shoe_tray/"):
                m.geom_rgba[g, :3] = TRAY_COLOURS[scene["tray_colour"]]

    def _local(self, view: SceneView, p: np.ndarray) -> np.ndarray:
        return view.body_mat(BOX).T @ (p - view.body_pos(BOX))

    def success(self, view: SceneView) -> bool:
        for name in SHOES:
            if view.holders(name):
                return False
            local = self._local(view, view.body_pos(name))
            outside = abs(local[0]) > LEN / 2 + 0.01 or abs(local[1]) > WID / 2 + 0.01
            # down: on the table or in the tray, allowing for one leaning on the tray's rim
            if not (outside and local[2] < SHOE[2] + 2 * TRAY_HALF[2] + 0.02):
                return False
        return True

    def expert(self, view: SceneView, scene: dict[str, Any]) -> Iterator[np.ndarray]:
        # rows: (opener, taker)
        b_pos, b_rot = view.body_pos(BOX), view.body_mat(BOX)
        hinge = b_pos + b_rot @ np.array([0.0, WID / 2, HGT])
        # the grip point, lid frame from the hinge: 5 mm above the ridge's centre, so the fingertips clear the lid
        ridge = np.array([0.0, -(WID - 0.012), LID_T + RIDGE[2] + GRIP_RISE])
        yaw = grasp_yaw(b_rot)
        pinch = top_down(yaw)  # fingers across the ridge: they open along the box's y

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

        # fingers across the shoe, which lies across the box: they open along the box's x
        down = top_down(yaw + np.pi / 2)
        # the spots in the tray, on its floor; the shoes go down across it, turned to the tray's yaw
        t_pos, t_rot = view.body_pos(TRAY), view.body_mat(TRAY)
        drops = [t_pos + t_rot @ np.array([sx, 0.0, 2 * TRAY_HALF[2]]) for sx in (SPOT_X, -SPOT_X)]
        put = top_down(grasp_yaw(t_rot) + np.pi / 2)
        # the shoe on the box's +x side first, to the spot on that side
        order = sorted(SHOES, key=lambda n: -self._local(view, view.body_pos(n))[0])
        for name, drop in zip(order, drops, strict=True):
            shoe = view.body_pos(name)
            grasp = shoe + [0.0, 0.0, SHOE[2] - 0.015]
            above = grasp + [0.0, 0.0, 0.10]
            yield np.stack([park, keypose_row(above, down, True)])
            yield np.stack([park, keypose_row(grasp, down, False)])  # down to the shoe, and close
            yield np.stack([park, keypose_row(above, down, False)])
            low = drop + [0.0, 0.0, SHOE[2] + 0.015 + (SHOE[2] - 0.015)]
            yield np.stack([park, keypose_row(low + [0.0, 0.0, 0.08], put, False)])  # over the spot, then down
            yield np.stack([park, keypose_row(low, put, True)])  # and let go
