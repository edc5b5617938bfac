"""The workcell: a table, two Pandas side by side facing +x, six cameras; mirror-symmetric about y = 0.

``build_workcell()`` returns an ``MjSpec`` that a task adds its objects to; ``Workcell`` wraps the
compiled model and data with the look-ups every other part needs (arm joints, TCPs, fingers, cameras).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from biroad.sim import constants as C
from biroad.sim.geometry import axes_to_quat_wxyz, look_at_axes, mat_to_quat
from biroad.sim.panda import FINGER_TRAVEL, HOME_QPOS, PandaNames, add_panda

# Collision bits: a geom collides with another if its contype meets the other's conaffinity.
WORLD_BIT, OBJECT_BIT, LEFT_BIT, RIGHT_BIT = 1, 2, 4, 8
ARM_BITS = (LEFT_BIT, RIGHT_BIT)
OBJECT_AFFINITY = WORLD_BIT | OBJECT_BIT | LEFT_BIT | RIGHT_BIT
PREFIXES = ("left/", "right/")

# Static cameras: position, target, fovy (degrees), image-up hint.
_STATIC_CAMERAS = {
    C.FRONT: ((1.55, 0.0, 1.70), (0.30, 0.0, 0.90), 52.0, (0.0, 0.0, 1.0)),
    C.OVERHEAD: ((0.45, 0.0, 2.10), (0.45, 0.0, 0.75), 55.0, (1.0, 0.0, 0.0)),
    C.OVER_SHOULDER_LEFT: ((-0.10, 1.00, 1.85), (0.60, -0.10, 0.80), 50.0, (0.0, 0.0, 1.0)),
    C.OVER_SHOULDER_RIGHT: ((-0.10, -1.00, 1.85), (0.60, 0.10, 0.80), 50.0, (0.0, 0.0, 1.0)),
}
WRIST_FOVY = 70.0
TABLE_RGBA = (0.62, 0.5, 0.38, 1.0)
MAX_IMAGE = 512  # largest offscreen image side


def build_workcell() -> mujoco.MjSpec:
    """The base scene, without task objects."""
    spec = mujoco.MjSpec()
    spec.modelname = "biroad_workcell"
    spec.compiler.degree = False
    spec.option.timestep = 0.002
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 5.0
    spec.visual.quality.shadowsize = 0
    spec.visual.quality.offsamples = 0
    spec.visual.quality.numslices = 16  # capsule tessellation: half MuJoCo's default, half the render time
    spec.visual.quality.numstacks = 8
    spec.visual.global_.offwidth = MAX_IMAGE
    spec.visual.global_.offheight = MAX_IMAGE
    spec.visual.map.znear = 0.005  # times the extent (2 m): 1 cm
    spec.visual.map.zfar = 5.0
    spec.stat.extent = 2.0
    spec.stat.center = [0.4, 0.0, 0.9]
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]
    spec.visual.rgba.haze = [0.3, 0.3, 0.32, 1.0]

    world = spec.worldbody
    world.add_light(name="sun", pos=[0.4, 0.0, 3.0], dir=[0.0, 0.0, -1.0], diffuse=[0.5, 0.5, 0.5], castshadow=False)
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[3.0, 3.0, 0.1],
        rgba=[0.45, 0.45, 0.47, 1.0],
        contype=WORLD_BIT,
        conaffinity=OBJECT_BIT,
    )
    x0, x1 = C.TABLE_X
    y0, y1 = C.TABLE_Y
    half = np.array([(x1 - x0) / 2, (y1 - y0) / 2, 0.025])
    world.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(half),
        pos=[(x0 + x1) / 2, (y0 + y1) / 2, C.TABLE_TOP_Z - half[2]],
        rgba=TABLE_RGBA,
        contype=WORLD_BIT,
        conaffinity=OBJECT_BIT | LEFT_BIT | RIGHT_BIT,
        friction=[0.8, 0.01, 0.001],
    )
    for lx in (x0 + 0.05, x1 - 0.05):
        for ly in (y0 + 0.05, y1 - 0.05):
            world.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[0.03, 0.03, (C.TABLE_TOP_Z - 0.05) / 2],
                pos=[lx, ly, (C.TABLE_TOP_Z - 0.05) / 2],
                rgba=[0.4, 0.32, 0.25, 1.0],
                contype=0,
                conaffinity=0,
            )

    for prefix, sign, bit in zip(PREFIXES, (1.0, -1.0), ARM_BITS, strict=True):
        other = RIGHT_BIT if bit == LEFT_BIT else LEFT_BIT
        add_panda(
            spec,
            prefix,
            pos=(C.ARM_BASE_X, sign * C.ARM_BASE_Y, C.TABLE_TOP_Z),
            contype=bit,
            conaffinity=WORLD_BIT | OBJECT_BIT | other,
            camera_fovy=WRIST_FOVY,
        )

    for name, (pos, target, fovy, up) in _STATIC_CAMERAS.items():
        world.add_camera(
            name=name, pos=list(pos), fovy=fovy, quat=list(axes_to_quat_wxyz(look_at_axes(pos, target, up)))
        )
    return spec


@dataclass(frozen=True)
class ArmIds:
    """Indices of one arm's elements in the compiled model."""

    qpos: np.ndarray  # (7,) qpos addresses of the arm joints
    dof: np.ndarray  # (7,) dof addresses
    act: np.ndarray  # (7,) actuator ids
    finger_qpos: np.ndarray  # (2,)
    finger_dof: np.ndarray  # (2,)
    gripper_act: int
    tcp_site: int
    hand_body: int
    finger_geoms: tuple[frozenset[int], frozenset[int]]  # geoms of finger 1 and finger 2
    arm_bodies: frozenset[int]  # every body of the arm (links, hand, fingers)


class Workcell:
    """A compiled scene with look-ups; the physics state lives in ``data``."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.arms = tuple(self._arm_ids(PandaNames(p)) for p in PREFIXES)
        self.camera_ids = {name: model.camera(self.camera_name(name)).id for name in C.CAMERAS}

    @staticmethod
    def camera_name(name: str) -> str:
        """Model name of a camera: the wrist cameras live in the hands."""
        if name == C.WRIST_LEFT:
            return PandaNames("left/").wrist_camera
        if name == C.WRIST_RIGHT:
            return PandaNames("right/").wrist_camera
        return name

    def _arm_ids(self, names: PandaNames) -> ArmIds:
        m = self.model
        joints = [m.joint(j) for j in names.joints]
        fingers = [m.joint(j) for j in names.fingers]
        base = m.body(names.base).id
        bodies = frozenset(b for b in range(m.nbody) if self._has_ancestor(b, base))
        finger_geoms = tuple(
            frozenset(np.flatnonzero(m.geom_bodyid == m.body(b).id).tolist()) for b in names.finger_bodies
        )
        return ArmIds(
            qpos=np.array([j.qposadr[0] for j in joints]),
            dof=np.array([j.dofadr[0] for j in joints]),
            act=np.array([m.actuator(a).id for a in names.actuators]),
            finger_qpos=np.array([j.qposadr[0] for j in fingers]),
            finger_dof=np.array([j.dofadr[0] for j in fingers]),
            gripper_act=m.actuator(names.gripper_actuator).id,
            tcp_site=m.site(names.tcp).id,
            hand_body=m.body(names.hand).id,
            finger_geoms=finger_geoms,  # type: ignore[arg-type]
            arm_bodies=bodies,
        )

    def _has_ancestor(self, body: int, ancestor: int) -> bool:
        while body > 0:
            if body == ancestor:
                return True
            body = int(self.model.body_parentid[body])
        return False

    # -- state ------------------------------------------------------------------------------------

    def reset_robots(self) -> None:
        """Both arms at home, grippers open, servos holding that posture."""
        d = self.data
        for arm in self.arms:
            d.qpos[arm.qpos] = HOME_QPOS
            d.qvel[arm.dof] = 0.0
            d.qpos[arm.finger_qpos] = FINGER_TRAVEL
            d.ctrl[arm.act] = HOME_QPOS
            d.ctrl[arm.gripper_act] = FINGER_TRAVEL

    def tcp_pose(self, arm: int) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) and rotation matrix (3, 3) of an arm's TCP."""
        sid = self.arms[arm].tcp_site
        return self.data.site_xpos[sid].copy(), self.data.site_xmat[sid].reshape(3, 3).copy()

    def gripper_opening(self, arm: int) -> float:
        """Distance between the finger pads (m), 0 to 0.08."""
        return float(self.data.qpos[self.arms[arm].finger_qpos].sum())

    def touches_anything(self, arm: int) -> bool:
        """Whether any body of ``arm`` is in contact with a body that is not its own (an object, the table, the
        other arm)."""
        d, body = self.data, self.model.geom_bodyid
        mine = self.arms[arm].arm_bodies
        for i in range(d.ncon):
            c = d.contact[i]
            if (int(body[c.geom1]) in mine) != (int(body[c.geom2]) in mine):
                return True
        return False

    def proprio(self, gripper_open: np.ndarray) -> np.ndarray:
        """Current end-effector state ``(2, 8)``: TCP xyz, quaternion xyzw, commanded gripper open."""
        out = np.zeros((2, C.KEYPOSE_DIM))
        for i in range(2):
            pos, rot = self.tcp_pose(i)
            out[i, :3] = pos
            out[i, 3:7] = mat_to_quat(rot)
            out[i, 7] = float(gripper_open[i])
        return out
