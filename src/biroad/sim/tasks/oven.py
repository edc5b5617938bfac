"""Take tray out of oven: one arm opens the oven door, the other takes the tray out.

A countertop oven with a side-hinged door (the hinge side decides the roles) and a baking tray on a
rack inside; the tray has a small fin on its front rim to take it by. Base configuration: the oven
stands left of the centre, turned towards the left arm, hinge on its left: the left arm (role 0,
*opener*) swings the door open towards itself; the right arm (role 1, *taker*) reaches in, takes the
tray by its fin and pulls it out. Reversed: the mirror image (a mirrored oven).

Success: the tray is entirely out of the oven.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import mujoco
import numpy as np

from biroad.sim import constants as C
from biroad.sim.geometry import gripper_rot, top_down, yaw_quat
from biroad.sim.tasks.base import SceneView, Task, keypose_row, register_task
from biroad.sim.tasks.parts import SideDoor, panel
from biroad.sim.workcell import OBJECT_AFFINITY, OBJECT_BIT

OVEN, DOOR, TRAY = "oven", "oven_door", "tray"
HINGE = "oven/hinge"
DEPTH, WIDTH, HEIGHT, WALL = 0.28, 0.32, 0.34, 0.012  # oven frame: +x is the front normal
RACK_Z = 0.14  # the tray rests at this height inside
TRAY_HALF = (0.10, 0.10, 0.004)  # tray half sizes: 20 x 20 cm, 8 mm plate
RIM = 0.012  # rim height
FIN = (0.02, 0.0035, 0.018)  # the fin's half sizes (along x, y, z), on the front rim ...
FIN_Y = 0.045  # ... off the centre, on the side away from the hinge (where the open door leaves room)
DOOR_SPEC = SideDoor(front=DEPTH / 2, width=WIDTH, z0=0.0, height=HEIGHT, handle_z=0.25)
OPEN_ANGLES = np.radians([20, 40, 56, 70])
APPROACH_PITCH = 0.35
TAKE_PITCH = 0.35  # the taker's approach, below the horizontal
PULL = 0.33  # how far the taker pulls the tray out

# Randomisation of the base configuration (base frame).
OVEN_X = (0.66, 0.74)
OVEN_Y = (0.02, 0.14)
OVEN_TURN = (-0.15, 0.30)  # rad: > 0 turns the front towards the left arm
COLOURS = ((0.2, 0.2, 0.22), (0.6, 0.6, 0.62), (0.55, 0.15, 0.12))


@register_task("take_tray_out_of_oven")
class TakeTrayOutOfOven(Task):
    instruction = "take the tray out of the oven"
    roles = ("opener", "taker")
    graspables = (DOOR, TRAY)
    state_bodies = (OVEN, DOOR, TRAY)
    state_joints = (HINGE,)

    def build(self, spec: mujoco.MjSpec, *, mirrored: bool) -> None:
        dark = [*COLOURS[0], 1.0]
        oven = spec.worldbody.add_body(name=OVEN, mocap=True, pos=[0.74, 0.06, C.TABLE_TOP_Z])
        d, w, h, t = DEPTH / 2, WIDTH / 2, HEIGHT, WALL / 2
        panel(oven, "oven/bottom", (0, 0, t), (d, w, t), dark)
        panel(oven, "oven/top", (0, 0, h - t), (d, w, t), dark)
        panel(oven, "oven/back", (-d + t, 0, h / 2), (t, w, h / 2), dark)
        for side in (-1, 1):
            panel(oven, f"oven/side{side:+d}", (0, side * (w - t), h / 2), (d, t, h / 2), dark)
            # the rack's rails the tray rests on
            panel(
                oven,
                f"oven/rail{side:+d}",
                (-0.01, side * (TRAY_HALF[1] + 0.005), RACK_Z - 0.004),
                (d - 0.03, 0.015, 0.004),
                [0.6, 0.6, 0.6, 1.0],
                friction=(0.3, 0.01, 0.001),
            )
        DOOR_SPEC.build(oven, name=DOOR, joint=HINGE, prefix="oven", mirrored=mirrored, rgba=[0.15, 0.15, 0.17, 1.0])
        spec.add_exclude(bodyname1="world", bodyname2=OVEN)

        tray = spec.worldbody.add_body(name=TRAY, pos=[0.7, 0.06, C.TABLE_TOP_Z + RACK_Z + TRAY_HALF[2]])
        tray.add_freejoint(name=f"{TRAY}/free")
        steel = [0.75, 0.75, 0.78, 1.0]
        tx, ty, tz = TRAY_HALF
        col = {"contype": OBJECT_BIT, "conaffinity": OBJECT_AFFINITY, "friction": [0.3, 0.01, 0.001]}
        tray.add_geom(
            name=f"{TRAY}/plate", type=mujoco.mjtGeom.mjGEOM_BOX, size=[tx, ty, tz], rgba=steel, mass=0.25, **col
        )
        for sx in (-1, 1):
            tray.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[0.003, ty, RIM / 2],
                pos=[sx * (tx - 0.003), 0, tz + RIM / 2],
                rgba=steel,
                mass=0.02,
                **col,
            )
        for sy in (-1, 1):
            tray.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[tx, 0.003, RIM / 2],
                pos=[0, sy * (ty - 0.003), tz + RIM / 2],
                rgba=steel,
                mass=0.02,
                **col,
            )
        fin_y = -FIN_Y if mirrored else FIN_Y  # the tray is chiral (its fin): mirrored with the oven
        tray.add_geom(
            name=f"{TRAY}/fin",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(FIN),
            pos=[tx + FIN[0] - 0.006, fin_y, tz + FIN[2]],
            rgba=[0.3, 0.3, 0.33, 1.0],
            mass=0.01,
            contype=OBJECT_BIT,
            conaffinity=OBJECT_AFFINITY,
            friction=[1.5, 0.01, 0.001],
        )

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return {
            "oven_pos": np.array([rng.uniform(*OVEN_X), rng.uniform(*OVEN_Y), C.TABLE_TOP_Z]),
            "oven_turn": float(rng.uniform(*OVEN_TURN)),
            "tray_shift": float(rng.uniform(-0.02, 0.02)),  # the tray's place on the rack
            "colour": int(rng.integers(len(COLOURS))),
        }

    def place(self, view: SceneView, scene: dict[str, Any]) -> None:
        q = yaw_quat(np.pi - scene["oven_turn"])
        view.set_mocap_pose(OVEN, scene["oven_pos"], q)
        view.set_joint_qpos(HINGE, 0.0)
        yaw = np.pi - scene["oven_turn"]
        front = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        tray = scene["oven_pos"] + front * (-0.01 + scene["tray_shift"]) + [0.0, 0.0, RACK_Z + TRAY_HALF[2]]
        view.set_free_pose(TRAY, tray, q)
        m = view.model
        for g in range(m.ngeom):
            if m.geom(g).name.startswith("oven/") and m.geom(g).name.split("/")[1].startswith(
                ("top", "side", "back", "bottom")
            ):
                m.geom_rgba[g, :3] = COLOURS[scene["colour"]]

    def success(self, view: SceneView) -> bool:
        local = view.body_mat(OVEN).T @ (view.body_pos(TRAY) - view.body_pos(OVEN))
        return bool(local[0] - TRAY_HALF[0] > DEPTH / 2 + 0.005)

    def expert(self, view: SceneView, scene: dict[str, Any]) -> Iterator[np.ndarray]:
        # rows: (opener, taker)
        o_pos, o_rot = view.body_pos(OVEN), view.body_mat(OVEN)
        n = o_rot[:, 0]
        wait = keypose_row([0.40, -0.50, 1.10], top_down(0.0), True)
        p0, g0 = DOOR_SPEC.handle_grip(o_pos, o_rot, 0.0, APPROACH_PITCH)
        yield np.stack([keypose_row(p0 - 0.10 * g0[:, 2], g0, True), wait])
        yield np.stack([keypose_row(p0, g0, True), wait])
        yield np.stack([keypose_row(p0, g0, False), wait])
        for angle in OPEN_ANGLES:
            p, g = DOOR_SPEC.handle_grip(o_pos, o_rot, float(angle), APPROACH_PITCH)
            yield np.stack([keypose_row(p, g, False), wait])
        # the opener lets go, moves up off the handle and parks; then the taker reaches in for the fin
        yield np.stack([keypose_row(p, g, True), wait])
        yield np.stack([keypose_row(p + [0.0, 0.0, 0.12], g, True), wait])  # up, clear of the handle's top
        park = keypose_row([0.40, 0.50, 1.10], top_down(0.0), True)  # on its own side, out of the way
        t_pos, t_rot = view.body_pos(TRAY), view.body_mat(TRAY)
        # the fin's upper part: the finger pads (2 cm tall) then clear the tray's rim
        fin = t_pos + t_rot @ np.array([TRAY_HALF[0] + FIN[0] - 0.006, FIN_Y, TRAY_HALF[2] + 1.6 * FIN[2]])
        # into the oven, pitched down a little (keeps the forearm off the table), fingers horizontal
        into = -np.cos(TAKE_PITCH) * n + np.array([0.0, 0.0, -np.sin(TAKE_PITCH)])
        grip = gripper_rot(approach=into, fingers=np.cross((0.0, 0.0, 1.0), n))
        yield np.stack([park, keypose_row(fin - 0.12 * into, grip, True)])
        yield np.stack([park, keypose_row(fin, grip, True)])
        yield np.stack([park, keypose_row(fin, grip, False)])
        out = fin + PULL * n + [0.0, 0.0, 0.01]
        yield np.stack([park, keypose_row(out, grip, False)])
        yield np.stack([park, keypose_row(out + [0.0, 0.0, 0.08], grip, False)])
