"""Building blocks shared by the task families: box panels, side-hinged doors, grasp yaws."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from biroad.sim.geometry import gripper_rot, rot_z
from biroad.sim.workcell import OBJECT_AFFINITY, OBJECT_BIT

METAL = (0.3, 0.3, 0.33, 1.0)


def grasp_yaw(item_rot: np.ndarray) -> float:
    """The top-down grasp yaw closest to the home posture (|yaw| <= 45 degrees) for a square bar."""
    x = item_rot[:, 0]
    yaw = float(np.arctan2(x[1], x[0]))
    return float((yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)


def panel(body: mujoco.MjsBody, name: str, centre, half, rgba, *, friction=(0.8, 0.01, 0.001)) -> None:
    """A colliding box geom (an object's wall, floor, shelf...)."""
    body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=list(centre),
        size=list(half),
        rgba=list(rgba),
        contype=OBJECT_BIT,
        conaffinity=OBJECT_AFFINITY,
        friction=list(friction),
    )


def decor(body: mujoco.MjsBody, geom_type: mujoco.mjtGeom, size, pos, rgba, *, quat=None) -> None:
    """A visual-only geom (no collision, no mass): a label, a seam, a sole."""
    kw = {} if quat is None else {"quat": list(quat)}
    body.add_geom(
        type=geom_type, size=list(size), pos=list(pos), rgba=list(rgba), contype=0, conaffinity=0, mass=0, **kw
    )


@dataclass(frozen=True)
class SideDoor:
    """A door on a vertical hinge at the front of a box-shaped object, with a vertical bar handle.

    In the object's frame (+x the front normal, z up, origin at the bottom centre) the door covers the
    front face ``x = front``; its hinge runs up the edge at ``y = -width / 2`` (base; the mirrored object
    has it at ``+width / 2``) and the door opens outwards, turning about -z (+z when mirrored).
    Facing the robots (turned by about pi), the base object's hinge is on the world's left.
    """

    front: float  # x of the front face
    width: float  # door width (y)
    z0: float  # door bottom
    height: float  # door height
    handle_in: float = 0.035  # the handle's distance from the door's free edge
    handle_out: float = 0.04  # its standoff from the door
    handle_z: float = 0.25  # its height (object frame)
    thickness: float = 0.012

    @property
    def radius(self) -> float:
        """The handle's distance from the hinge line, along the door."""
        return self.width - self.handle_in

    def build(
        self,
        parent: mujoco.MjsBody,
        *,
        name: str,
        joint: str,
        prefix: str,
        mirrored: bool,
        rgba,
        mass: float = 0.5,
        max_angle: float = 1.75,
    ) -> None:
        s = 1.0 if mirrored else -1.0
        t = self.thickness / 2
        door = parent.add_body(name=name, pos=[self.front + t, s * self.width / 2, 0.0])  # the hinge line
        door.mass = mass
        door.inertia = [0.01, 0.01, 0.01]
        door.ipos = [0, -s * self.width / 2, self.z0 + self.height / 2]
        door.explicitinertial = True
        door.add_joint(
            name=joint,
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, s],
            range=[0.0, max_angle],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            damping=0.5,
            armature=0.02,
        )
        panel(
            door,
            f"{prefix}/door",
            (0, -s * self.width / 2, self.z0 + self.height / 2),
            (t, self.width / 2 - 0.002, self.height / 2 - 0.002),
            rgba,
        )
        hy = -s * self.radius
        for dz in (-0.05, 0.05):
            panel(
                door,
                f"{prefix}/handle_post{dz:+.2f}",
                (self.handle_out / 2 + t, hy, self.handle_z + dz),
                (self.handle_out / 2, 0.006, 0.006),
                METAL,
            )
        door.add_geom(
            name=f"{prefix}/handle",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            pos=[self.handle_out + t, hy, self.handle_z],
            size=[0.008, 0.06, 0],
            rgba=list(METAL),
            contype=OBJECT_BIT,
            conaffinity=OBJECT_AFFINITY,
            friction=[1.5, 0.01, 0.001],
        )

    def handle_grip(
        self, body_pos: np.ndarray, body_rot: np.ndarray, angle: float, pitch: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Where a gripper holds the handle once the door has turned by ``angle`` (base frame), and its
        rotation: approaching the door ``pitch`` rad below the horizontal, fingers horizontal."""
        hinge = body_pos + body_rot @ np.array([self.front + self.thickness / 2, -self.width / 2, 0.0])
        r = body_rot @ rot_z(-angle)
        out = r[:, 0]  # the door's outward normal
        p = hinge + r @ np.array([self.handle_out + self.thickness / 2, self.radius, self.handle_z])
        approach = -np.cos(pitch) * out + np.array([0.0, 0.0, -np.sin(pitch)])
        return p, gripper_rot(approach=approach, fingers=np.cross(out, (0.0, 0.0, 1.0)))
