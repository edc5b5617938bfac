"""A Franka Emika Panda arm with its parallel gripper, built from primitives with ``mujoco.MjSpec``.

Kinematics are Franka's published ones (modified DH, in MuJoCo's frame convention: every joint turns
about its body's local z):

    joint  a (m)     d (m)   alpha      limits (rad)
    1      0         0.333   0          [-2.8973, 2.8973]
    2      0         0       -pi/2      [-1.7628, 1.7628]
    3      0         0.316   pi/2       [-2.8973, 2.8973]
    4      0.0825    0       pi/2       [-3.0718, -0.0698]
    5      -0.0825   0.384   -pi/2      [-2.8973, 2.8973]
    6      0         0       pi/2       [-0.0175, 3.7525]
    7      0.088     0       pi/2       [-2.8973, 2.8973]
    flange d = 0.107; hand rotated -pi/4 about z; TCP 0.1034 beyond the flange (between the fingertips)

The gripper's two fingers slide 0-0.04 m each (0.08 m stroke), coupled to move together. Links are
capsules around the segments between joint origins, so the collision and visual geometry are the same
few primitives (cheap to simulate and to render). Masses follow Franka's data sheet roughly; bodies are
gravity-compensated, as the real robot's controller does.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from biroad.sim.geometry import axes_to_quat_wxyz, look_at_axes

# (body offset in the parent frame, body quaternion wxyz, mass kg)
_LINKS: tuple[tuple[tuple[float, float, float], tuple[float, float, float, float], float], ...] = (
    ((0.0, 0.0, 0.333), (1.0, 0.0, 0.0, 0.0), 2.74),  # link1
    ((0.0, 0.0, 0.0), (0.7071068, -0.7071068, 0.0, 0.0), 2.74),  # link2
    ((0.0, -0.316, 0.0), (0.7071068, 0.7071068, 0.0, 0.0), 2.38),  # link3
    ((0.0825, 0.0, 0.0), (0.7071068, 0.7071068, 0.0, 0.0), 2.38),  # link4
    ((-0.0825, 0.384, 0.0), (0.7071068, -0.7071068, 0.0, 0.0), 2.74),  # link5
    ((0.0, 0.0, 0.0), (0.7071068, 0.7071068, 0.0, 0.0), 1.55),  # link6
    ((0.088, 0.0, 0.0), (0.7071068, 0.7071068, 0.0, 0.0), 0.54),  # link7
)
JOINT_LIMITS = np.array(
    [
        [-2.8973, 2.8973],
        [-1.7628, 1.7628],
        [-2.8973, 2.8973],
        [-3.0718, -0.0698],
        [-2.8973, 2.8973],
        [-0.0175, 3.7525],
        [-2.8973, 2.8973],
    ]
)
# A "ready" posture: hand pointing down in front of the base.
HOME_QPOS = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785398])
FLANGE = 0.107
TCP_OFFSET = 0.1034  # flange -> point between the fingertips
FINGER_BASE = 0.0584  # hand -> finger bodies
FINGER_TRAVEL = 0.04  # per finger
KP = (4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0)
TORQUE = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
GRIPPER_KP = 600.0
GRIPPER_FORCE = 30.0  # N, the finger actuator's force limit
LINK_RADIUS = 0.055

WHITE = (0.93, 0.93, 0.93, 1.0)
GREY = (0.35, 0.35, 0.38, 1.0)
DARK = (0.15, 0.15, 0.15, 1.0)


@dataclass(frozen=True)
class PandaNames:
    """Names of the elements of one arm (prefix ``left/`` or ``right/``)."""

    prefix: str

    def joint(self, i: int) -> str:
        return f"{self.prefix}joint{i}"

    @property
    def joints(self) -> tuple[str, ...]:
        return tuple(self.joint(i) for i in range(1, 8))

    @property
    def fingers(self) -> tuple[str, str]:
        return (f"{self.prefix}finger_joint1", f"{self.prefix}finger_joint2")

    @property
    def finger_bodies(self) -> tuple[str, str]:
        return (f"{self.prefix}finger1", f"{self.prefix}finger2")

    @property
    def actuators(self) -> tuple[str, ...]:
        return tuple(f"{self.prefix}act{i}" for i in range(1, 8))

    @property
    def gripper_actuator(self) -> str:
        return f"{self.prefix}gripper"

    @property
    def hand(self) -> str:
        return f"{self.prefix}hand"

    @property
    def tcp(self) -> str:
        return f"{self.prefix}tcp"

    @property
    def base(self) -> str:
        return f"{self.prefix}link0"

    @property
    def wrist_camera(self) -> str:
        return f"{self.prefix}wrist_camera"


def _capsule(body: mujoco.MjsBody, a, b, radius: float, rgba, contype: int, conaffinity: int) -> None:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if np.linalg.norm(b - a) < 1e-6:
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[radius, 0, 0],
            pos=a,
            rgba=rgba,
            contype=contype,
            conaffinity=conaffinity,
        )
        return
    body.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[*a, *b],
        size=[radius, 0, 0],
        rgba=rgba,
        contype=contype,
        conaffinity=conaffinity,
    )


def add_panda(
    spec: mujoco.MjSpec,
    prefix: str,
    *,
    pos: tuple[float, float, float],
    yaw: float = 0.0,
    contype: int,
    conaffinity: int,
    camera_fovy: float = 70.0,
) -> PandaNames:
    """Add one Panda to ``spec``'s world body; returns its element names.

    Args:
        prefix: name prefix, e.g. ``"left/"``.
        pos: base position (world).
        yaw: base rotation about world z (0: the arm faces +x).
        contype, conaffinity: collision bits of the arm's links 2-7, hand and fingers (the base and
            link 1 never collide: they stand on the table).
    """
    if spec.compiler.degree:
        raise ValueError("add_panda needs a spec with angles in radians: set spec.compiler.degree = False")
    names = PandaNames(prefix)
    world = spec.worldbody
    base = world.add_body(name=names.base, pos=list(pos), quat=[np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    base.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.09, 0.03, 0],
        pos=[0, 0, 0.03],
        rgba=GREY,
        contype=0,
        conaffinity=0,
    )
    _capsule(base, (0, 0, 0.06), (0, 0, 0.16), 0.07, WHITE, 0, 0)

    parent = base
    child_offsets = [np.array(off) for off, _, _ in _LINKS[1:]] + [np.array((0.0, 0.0, FLANGE))]
    for i, ((off, quat, mass), nxt) in enumerate(zip(_LINKS, child_offsets, strict=True), start=1):
        body = parent.add_body(name=f"{prefix}link{i}", pos=list(off), quat=list(quat), gravcomp=1.0)
        body.mass = mass
        body.ipos = list(0.5 * nxt)
        body.inertia = [0.02 * mass] * 3
        body.explicitinertial = True
        lo, hi = JOINT_LIMITS[i - 1]
        body.add_joint(
            name=names.joint(i),
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, 1],
            range=[lo, hi],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            armature=0.1,
            damping=1.0,
        )
        col = (contype, conaffinity) if i >= 2 else (0, 0)
        rgba = WHITE if i not in (4, 7) else GREY
        # joint housing along the joint axis, then the segment to the next joint
        _capsule(body, (0, 0, -0.05), (0, 0, 0.05), LINK_RADIUS, rgba, *col)
        _capsule(body, (0, 0, 0), nxt, LINK_RADIUS * 0.9, rgba, *col)
        parent = body

    # hand: rotated -45 degrees about the flange axis, so the fingers open along link7's diagonal
    hand = parent.add_body(name=names.hand, pos=[0, 0, FLANGE], quat=[0.9238795, 0, 0, -0.3826834], gravcomp=1.0)
    hand.mass = 0.73
    hand.ipos = [0, 0, 0.03]
    hand.inertia = [0.002, 0.002, 0.001]
    hand.explicitinertial = True
    hand.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.025, 0.095, 0.025],
        pos=[0, 0, 0.032],
        rgba=WHITE,
        contype=contype,
        conaffinity=conaffinity,
    )
    _capsule(hand, (0, 0, -0.01), (0, 0, 0.01), 0.045, WHITE, contype, conaffinity)
    hand.add_site(name=names.tcp, pos=[0, 0, TCP_OFFSET], size=[0.005, 0, 0], rgba=[1, 0, 0, 0], group=4)
    cam_pos = np.array([0.085, 0.0, -0.01])
    hand.add_camera(
        name=names.wrist_camera,
        pos=list(cam_pos),
        fovy=camera_fovy,
        quat=list(axes_to_quat_wxyz(look_at_axes(cam_pos, (0.0, 0.0, 0.25), up=(1, 0, 0)))),
    )

    for k, sign in ((1, 1.0), (2, -1.0)):
        finger = hand.add_body(name=f"{prefix}finger{k}", pos=[0, 0, FINGER_BASE], gravcomp=1.0)
        finger.mass = 0.03
        finger.inertia = [1e-5, 1e-5, 1e-5]
        finger.explicitinertial = True
        finger.add_joint(
            name=names.fingers[k - 1],
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=[0, sign, 0],
            range=[0.0, FINGER_TRAVEL],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            damping=20.0,
            armature=0.05,
        )
        # pad: inner face at the joint position, 1.2 cm thick, 2 cm wide, 5 cm long
        finger.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.01, 0.006, 0.025],
            pos=[0, sign * 0.006, 0.024],
            rgba=DARK,
            contype=contype,
            conaffinity=conaffinity,
            friction=[1.5, 0.01, 0.001],
            solref=[0.005, 1.0],
        )

    # the fingers move together; one position actuator drives their mean opening
    eq = spec.add_equality(
        name=f"{prefix}finger_coupling",
        type=mujoco.mjtEq.mjEQ_JOINT,
        name1=names.fingers[0],
        name2=names.fingers[1],
    )
    eq.data[:5] = [0, 1, 0, 0, 0]
    tendon = spec.add_tendon(name=f"{prefix}finger_mean")
    tendon.wrap_joint(names.fingers[0], 0.5)
    tendon.wrap_joint(names.fingers[1], 0.5)
    grip = spec.add_actuator(
        name=names.gripper_actuator, target=f"{prefix}finger_mean", trntype=mujoco.mjtTrn.mjTRN_TENDON
    )
    grip.set_to_position(kp=GRIPPER_KP, kv=20.0)
    grip.ctrlrange = [0.0, FINGER_TRAVEL]
    grip.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    grip.forcerange = [-GRIPPER_FORCE, GRIPPER_FORCE]
    grip.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE

    for i, (kp, torque) in enumerate(zip(KP, TORQUE, strict=True), start=1):
        act = spec.add_actuator(name=names.actuators[i - 1], target=names.joint(i), trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp, kv=0.1 * kp)
        act.ctrlrange = list(JOINT_LIMITS[i - 1])
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-torque, torque]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    return names
