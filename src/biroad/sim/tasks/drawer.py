"""Put item in drawer: one arm opens the drawer, the other puts the item inside.

The cabinet's pose decides the roles. Base configuration: the cabinet stands in the left half, its
front turned towards the left arm (role 0, *opener*), and the item lies in the right half for the
right arm (role 1, *placer*). The cabinet's turn is randomised widely (from 9 degrees away from the
left arm to 29 degrees towards it), so the policy must read the drawer's pose. Reversed: the mirror image.

Success: the item rests inside the drawer and no gripper holds it.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import mujoco
import numpy as np

from biroad.sim import constants as C
from biroad.sim.geometry import gripper_rot, rot_z, top_down, yaw_quat
from biroad.sim.tasks.base import SceneView, Task, keypose_row, register_task
from biroad.sim.tasks.parts import grasp_yaw, panel
from biroad.sim.workcell import OBJECT_AFFINITY, OBJECT_BIT

CABINET, DRAWER, ITEM = "cabinet", "drawer", "drawer_item"
SLIDE = "drawer/slide"
ITEM_HALF = 0.0225

# cabinet geometry (cabinet frame: +x is the front normal, origin at the bottom centre)
CAB_DEPTH, CAB_WIDTH, CAB_HEIGHT, WALL = 0.30, 0.36, 0.22, 0.01
DRAWER_Z0 = 0.09  # the drawer's opening spans z in [DRAWER_Z0, CAB_HEIGHT - WALL]
INNER = (0.125, 0.15)  # half depth and half width of the drawer's inside
DRAWER_BOTTOM = DRAWER_Z0 + 0.006  # top of the drawer's floor
DRAWER_WALL_TOP = DRAWER_BOTTOM + 0.085
HANDLE = np.array([CAB_DEPTH / 2 + 0.045, 0.0, 0.152])  # handle centre on the closed drawer
OPEN_TRAVEL = 0.16  # how far the expert pulls (the slide allows 0.20)
HANDLE_PITCH = 0.6  # rad: the opener approaches the handle from above the horizontal (easier on the wrist)

# Randomisation of the base configuration (base frame).
CAB_X = (0.70, 0.80)
CAB_Y = (0.04, 0.18)
CAB_TURN = (-0.15, 0.50)  # rad: > 0 turns the front towards the left arm
ITEM_X = (0.32, 0.52)
ITEM_Y = (-0.38, -0.08)
ITEM_CLEARANCE = 0.13  # m between the item and the cabinet's footprint (room for the hand)
ITEM_YAW = (-np.pi / 4, np.pi / 4)
CAB_COLOURS = ((0.85, 0.85, 0.8), (0.55, 0.42, 0.3), (0.45, 0.55, 0.65))
ITEM_COLOURS = ((0.2, 0.6, 0.9), (0.9, 0.3, 0.2), (0.25, 0.75, 0.35), (0.95, 0.8, 0.15))


@register_task("put_item_in_drawer")
class PutItemInDrawer(Task):
    instruction = "open the drawer and put the item inside"
    roles = ("opener", "placer")
    graspables = (DRAWER, ITEM)
    state_bodies = (CABINET, DRAWER, ITEM)
    state_joints = (SLIDE,)

    def build(self, spec: mujoco.MjSpec, *, mirrored: bool) -> None:
        wood = [*CAB_COLOURS[0], 1.0]
        cab = spec.worldbody.add_body(name=CABINET, mocap=True, pos=[0.7, 0.2, C.TABLE_TOP_Z])
        d, w, h, t = CAB_DEPTH / 2, CAB_WIDTH / 2, CAB_HEIGHT, WALL / 2
        panel(cab, "cabinet/bottom", (0, 0, t), (d, w, t), wood)
        panel(cab, "cabinet/top", (0, 0, h - t), (d, w, t), wood)
        panel(cab, "cabinet/back", (-d + t, 0, h / 2), (t, w, h / 2), wood)
        for side in (-1, 1):
            panel(cab, f"cabinet/side{side:+d}", (0, side * (w - t), h / 2), (d, t, h / 2), wood)
        panel(cab, "cabinet/front_low", (d - t, 0, DRAWER_Z0 / 2), (t, w, DRAWER_Z0 / 2), wood)
        panel(cab, "cabinet/shelf", (0, 0, DRAWER_Z0 - t), (d, w, t), wood)

        drawer = cab.add_body(name=DRAWER, pos=[0, 0, 0])
        drawer.mass = 0.6
        drawer.inertia = [0.005, 0.005, 0.005]
        drawer.ipos = [0, 0, DRAWER_BOTTOM]
        drawer.explicitinertial = True
        drawer.add_joint(
            name=SLIDE,
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=[1, 0, 0],
            range=[0.0, 0.20],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            damping=8.0,
            armature=0.2,
            frictionloss=0.5,
        )
        front = [*CAB_COLOURS[0], 1.0]
        ix, iy = INNER
        wall_h = (DRAWER_WALL_TOP - DRAWER_Z0) / 2
        panel(drawer, "drawer/floor", (0, 0, DRAWER_Z0 + 0.003), (ix + 0.01, iy + 0.01, 0.0025), front)
        panel(drawer, "drawer/back", (-ix - 0.005, 0, DRAWER_Z0 + wall_h), (0.005, iy + 0.01, wall_h), front)
        for side in (-1, 1):
            panel(
                drawer,
                f"drawer/side{side:+d}",
                (0, side * (iy + 0.005), DRAWER_Z0 + wall_h),
                (ix + 0.01, 0.005, wall_h),
                front,
            )
        face_h = (CAB_HEIGHT - WALL - DRAWER_Z0) / 2 - 0.004  # 4 mm clear of the cabinet's top panel
        panel(
            drawer,
            "drawer/face",
            (d + 0.008, 0, DRAWER_Z0 + face_h + 0.002),
            (0.006, w - 0.012, face_h),
            front,
        )
        metal = [0.25, 0.25, 0.28, 1.0]
        for dz in (-0.03, 0.03):
            panel(
                drawer,
                f"drawer/handle_post{dz:+.2f}",
                (HANDLE[0] - 0.022, 0, HANDLE[2] + dz),
                (0.017, 0.006, 0.006),
                metal,
            )
        drawer.add_geom(
            name="drawer/handle",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            pos=list(HANDLE),
            size=[0.008, 0.04, 0],
            rgba=metal,
            contype=OBJECT_BIT,
            conaffinity=OBJECT_AFFINITY,
            friction=[1.5, 0.01, 0.001],
        )
        spec.add_exclude(bodyname1="world", bodyname2=CABINET)  # the cabinet stands on the table

        item = spec.worldbody.add_body(name=ITEM, pos=[0.4, -0.2, C.TABLE_TOP_Z + ITEM_HALF])
        item.add_freejoint(name=f"{ITEM}/free")
        item.add_geom(
            name=f"{ITEM}/geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[ITEM_HALF] * 3,
            rgba=[*ITEM_COLOURS[0], 1.0],
            mass=0.1,
            contype=OBJECT_BIT,
            conaffinity=OBJECT_AFFINITY,
            friction=[1.0, 0.01, 0.001],
        )

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        cab = np.array([rng.uniform(*CAB_X), rng.uniform(*CAB_Y), C.TABLE_TOP_Z])
        turn = float(rng.uniform(*CAB_TURN))
        yaw = np.pi - turn
        for _ in range(1000):  # rejection sampling: the item must leave room for the hand
            item = np.array([rng.uniform(*ITEM_X), rng.uniform(*ITEM_Y), C.TABLE_TOP_Z + ITEM_HALF])
            local = rot_z(yaw).T @ (item - cab)
            gap = np.hypot(max(abs(local[0]) - CAB_DEPTH / 2, 0.0), max(abs(local[1]) - CAB_WIDTH / 2, 0.0))
            if gap >= ITEM_CLEARANCE:
                break
        else:  # pragma: no cover (the ranges always leave room)
            raise RuntimeError("put_item_in_drawer: found no item position clear of the cabinet")
        return {
            "cabinet_pos": cab,
            "cabinet_turn": turn,
            "item_pos": item,
            "item_yaw": float(rng.uniform(*ITEM_YAW)),
            "cabinet_colour": int(rng.integers(len(CAB_COLOURS))),
            "item_colour": int(rng.integers(len(ITEM_COLOURS))),
        }

    def place(self, view: SceneView, scene: dict[str, Any]) -> None:
        # front normal (-cos t, sin t): t > 0 faces the left arm
        view.set_mocap_pose(CABINET, scene["cabinet_pos"], yaw_quat(np.pi - scene["cabinet_turn"]))
        view.set_joint_qpos(SLIDE, 0.0)
        view.set_free_pose(ITEM, scene["item_pos"], yaw_quat(scene["item_yaw"]))
        m = view.model
        for g in range(m.ngeom):
            name = m.geom(g).name
            if name.startswith(("cabinet/", "drawer/")) and "handle" not in name:
                m.geom_rgba[g, :3] = CAB_COLOURS[scene["cabinet_colour"]]
        m.geom_rgba[m.geom(f"{ITEM}/geom").id, :3] = ITEM_COLOURS[scene["item_colour"]]

    def _in_drawer_frame(self, view: SceneView, p: np.ndarray) -> np.ndarray:
        return view.body_mat(DRAWER).T @ (p - view.body_pos(DRAWER))

    def success(self, view: SceneView) -> bool:
        if view.holders(ITEM):
            return False
        local = self._in_drawer_frame(view, view.body_pos(ITEM))
        inside_xy = abs(local[0]) <= INNER[0] and abs(local[1]) <= INNER[1]
        inside_z = DRAWER_BOTTOM - 0.005 <= local[2] - ITEM_HALF <= DRAWER_WALL_TOP
        return bool(inside_xy and inside_z)

    def expert(self, view: SceneView, scene: dict[str, Any]) -> Iterator[np.ndarray]:
        # rows of every keypose: (opener, placer)
        cab_pos, cab_rot = view.body_pos(CABINET), view.body_mat(CABINET)
        normal = cab_rot[:, 0]  # the drawer's pull direction
        handle = cab_pos + cab_rot @ HANDLE
        approach = -np.cos(HANDLE_PITCH) * normal + np.array([0.0, 0.0, -np.sin(HANDLE_PITCH)])
        grip_handle = gripper_rot(approach=approach, fingers=np.cross(normal, (0.0, 0.0, 1.0)))
        item = view.body_pos(ITEM)
        grip_item = top_down(grasp_yaw(view.body_mat(ITEM)))

        yield np.stack(
            [
                keypose_row(handle - 0.10 * approach, grip_handle, True),
                keypose_row(item + [0, 0, 0.12], grip_item, True),
            ]
        )
        yield np.stack([keypose_row(handle, grip_handle, True), keypose_row(item, grip_item, True)])
        yield np.stack([keypose_row(handle, grip_handle, False), keypose_row(item, grip_item, False)])
        pulled = handle + OPEN_TRAVEL * normal
        lifted = item + [0, 0, 0.15]
        yield np.stack([keypose_row(pulled, grip_handle, False), keypose_row(lifted, grip_item, False)])
        # drop point: over the part of the drawer that sticks out of the cabinet, on the placer's side
        drawer_pos, drawer_rot = view.body_pos(DRAWER), view.body_mat(DRAWER)
        towards_placer = -np.sign(drawer_rot[1, 1]) * 0.06  # local y offset that lowers the world y
        drop_local = np.array([CAB_DEPTH / 2 - 0.05, towards_placer, DRAWER_WALL_TOP + ITEM_HALF + 0.035])
        drop = drawer_pos + drawer_rot @ drop_local
        yaw = float(np.arctan2(normal[1], normal[0]))
        grip_drop = top_down(grasp_yaw(rot_z(yaw)))
        above = drop + [0, 0, 0.05]
        yield np.stack([keypose_row(pulled, grip_handle, True), keypose_row(above, grip_drop, False)])
        side = np.cross((0.0, 0.0, 1.0), normal)
        side *= np.sign(side[1])  # along the drawer face, away from the placer
        retreat = pulled + 0.06 * side + [0.0, 0.0, 0.05]
        yield np.stack([keypose_row(retreat, grip_handle, True), keypose_row(drop, grip_drop, False)])
        yield np.stack([keypose_row(retreat, grip_handle, True), keypose_row(drop, grip_drop, True)])
        yield np.stack([keypose_row(retreat, grip_handle, True), keypose_row(above, grip_drop, True)])
