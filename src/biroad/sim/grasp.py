"""RLBench-style grasping: closing a gripper on a graspable object attaches it; opening releases it.

For every (arm, graspable body) pair the scene holds an inactive weld equality. When a gripper has
closed, the graspable body that both finger pads touch is attached by activating its weld with the
current relative pose (so nothing jumps); opening the gripper deactivates it. Graspable bodies can be
free objects or parts of articulated ones (a drawer with its handle).

The fingers close together (one actuator drives their mean opening), and the arm holds its pose stiffly. A
free object that one pad reaches first is pushed until the other pad meets it; a part on a hinge or a slide
often cannot move that way (a lid's ridge pinched across, near closed), so a hand a few millimetres off its
centre would stop with one pad on it and the other short of it. A real arm under impedance control gives
way sideways and closes on it; here a part on a joint is taken when one pad presses on its side and the other
is within ``ARTICULATED_REACH`` ahead of it along the fingers' travel (the hand would have moved at most half
that), welded where it is. A pad standing on top of a part does not count, and free objects need both pads.
"""

from __future__ import annotations

import mujoco
import numpy as np

from biroad.sim.workcell import Workcell

WELD_SOLREF = (0.004, 1.0)  # stiff: the object follows the hand within a millimetre
ARTICULATED_REACH = 0.03  # m: the free pad's gap to a part on a joint that the other pad touches


def weld_name(arm: int, body: str) -> str:
    return f"grasp/{'left' if arm == 0 else 'right'}/{body}"


def add_grasp_welds(spec: mujoco.MjSpec, graspables: list[str]) -> None:
    """Add the inactive welds between both hands and every graspable body (before compiling)."""
    for arm, prefix in enumerate(("left/", "right/")):
        for body in graspables:
            eq = spec.add_equality(
                name=weld_name(arm, body),
                type=mujoco.mjtEq.mjEQ_WELD,
                objtype=mujoco.mjtObj.mjOBJ_BODY,
                name1=f"{prefix}hand",
                name2=body,
            )
            eq.active = False
            eq.solref = list(WELD_SOLREF)


def _on_a_joint(model: mujoco.MjModel, body: int) -> bool:
    """Whether ``body``, or the nearest body above it that has joints, moves on hinges or slides (not free)."""
    while body > 0:
        n = model.body_jntnum[body]
        if n:
            adr = model.body_jntadr[body]
            return bool(np.all(model.jnt_type[adr : adr + n] != mujoco.mjtJoint.mjJNT_FREE))
        body = model.body_parentid[body]
    return False


class GraspManager:
    """Which arm holds which graspable body, and the welds that make it so."""

    def __init__(self, cell: Workcell, graspables: list[str]) -> None:
        m = cell.model
        self.cell = cell
        self.bodies = [m.body(b).id for b in graspables]
        self.names = {m.body(b).id: b for b in graspables}
        self.eq = {(arm, m.body(b).id): m.equality(weld_name(arm, b)).id for arm in (0, 1) for b in graspables}
        self.geom_body = m.geom_bodyid
        self.holding: list[int | None] = [None, None]
        self.first_grasper: dict[int, int] = {}  # body -> the arm that attached it first this episode
        self.articulated = {b: _on_a_joint(m, b) for b in self.bodies}
        colliding = (m.geom_contype | m.geom_conaffinity) != 0
        self.collision_geoms = {b: np.flatnonzero((m.geom_bodyid == b) & colliding).tolist() for b in self.bodies}

    def reset(self) -> None:
        self.cell.data.eq_active[:] = self.cell.model.eq_active0
        for key in self.eq.values():
            self.cell.data.eq_active[key] = 0
        self.holding = [None, None]
        self.first_grasper = {}

    def holds_articulated(self, arm: int) -> bool:
        """Whether ``arm`` holds a part that moves on a hinge or slide (a door, a lid, a drawer's handle)."""
        body = self.holding[arm]
        return body is not None and self.articulated[body]

    def held_by(self, body: int) -> list[int]:
        """Arms holding ``body``."""
        return [arm for arm in (0, 1) if self.holding[arm] == body]

    def _pinch(self, arm: int) -> np.ndarray:
        """The unit vector from ``arm``'s first finger pad to its second (the fingers' travel)."""
        f1, f2 = self.cell.arms[arm].finger_geoms
        line = self.cell.data.geom_xpos[min(f2)] - self.cell.data.geom_xpos[min(f1)]
        return line / np.linalg.norm(line)

    def _touched(self, arm: int, pinch: np.ndarray) -> tuple[tuple[set[int], set[int]], tuple[set[int], set[int]]]:
        """Per finger pad of ``arm``: the graspable bodies it touches, and those it presses on from the side
        (a contact normal within 45 degrees of ``pinch``, the fingers' travel; not a pad standing on top of it)."""
        d = self.cell.data
        f1, f2 = self.cell.arms[arm].finger_geoms
        touched: tuple[set[int], set[int]] = (set(), set())
        sideways: tuple[set[int], set[int]] = (set(), set())
        for i in range(d.ncon):
            c = d.contact[i]
            side = abs(c.frame[:3] @ pinch) >= np.cos(np.pi / 4)
            for g_finger, g_other in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
                body = int(self.geom_body[g_other])
                if body not in self.names:
                    continue
                pad = 0 if g_finger in f1 else 1 if g_finger in f2 else None
                if pad is not None:
                    touched[pad].add(body)
                    if side:
                        sideways[pad].add(body)
        return touched, sideways

    @staticmethod
    def _both(touched: tuple[set[int], set[int]]) -> int | None:
        both = touched[0] & touched[1]
        return min(both) if both else None  # min: deterministic if (unusually) two bodies qualify

    def touched_by_both_fingers(self, arm: int) -> int | None:
        """The graspable body whose geoms both finger pads of ``arm`` touch, if any."""
        return self._both(self._touched(arm, self._pinch(arm))[0])

    def _gap(self, arm: int, free: int, body: int, closing: np.ndarray) -> float:
        """How far the free pad ``free`` of ``arm`` is from ``body`` along ``closing`` (its unit direction of
        travel, m): the nearest point of ``body``'s collision geoms must lie ahead of the pad, within 45 degrees
        of ``closing``, and nearer than ``ARTICULATED_REACH``; ``inf`` when none does."""
        m, d = self.cell.model, self.cell.data
        best, fromto = np.inf, np.zeros(6)
        for pad in self.cell.arms[arm].finger_geoms[free]:
            for g in self.collision_geoms[body]:
                dist = mujoco.mj_geomDistance(m, d, pad, g, ARTICULATED_REACH, fromto)
                ahead = fromto[3:] - fromto[:3]
                if dist < ARTICULATED_REACH and ahead @ closing >= np.cos(np.pi / 4) * np.linalg.norm(ahead):
                    best = min(best, dist)
        return best

    def closed_on(self, arm: int) -> int | None:
        """The graspable body a gripper that has just closed takes: the one both pads touch, else a part on a
        joint that one pad presses on from the side with the other pad within ``ARTICULATED_REACH`` ahead of it
        (see the module)."""
        pinch = self._pinch(arm)  # pad 0 closes along +pinch, pad 1 along -pinch
        touched, sideways = self._touched(arm, pinch)
        both = self._both(touched)
        if both is not None:
            return both
        for k, bodies in enumerate(sideways):
            free = 1 - k
            for body in sorted(b for b in bodies if self.articulated[b]):
                if self._gap(arm, free, body, pinch if free == 0 else -pinch) < ARTICULATED_REACH:
                    return body
        return None

    def attach(self, arm: int, body: int) -> None:
        m, d = self.cell.model, self.cell.data
        hand = self.cell.arms[arm].hand_body
        eq = self.eq[(arm, body)]
        # relpose: the pose of the object in the hand frame, so the weld holds the current pose
        r_hand = d.xmat[hand].reshape(3, 3)
        rel_pos = r_hand.T @ (d.xpos[body] - d.xpos[hand])
        q_rel = np.empty(4)
        q_hand_inv = np.empty(4)
        mujoco.mju_negQuat(q_hand_inv, d.xquat[hand])
        mujoco.mju_mulQuat(q_rel, q_hand_inv, d.xquat[body])
        m.eq_data[eq, 0:3] = 0.0  # anchor at the object's origin
        m.eq_data[eq, 3:6] = rel_pos
        m.eq_data[eq, 6:10] = q_rel
        m.eq_data[eq, 10] = 1.0  # torque scale
        d.eq_active[eq] = 1
        self.holding[arm] = body
        self.first_grasper.setdefault(body, arm)

    def release(self, arm: int) -> None:
        body = self.holding[arm]
        if body is None:
            return
        self.cell.data.eq_active[self.eq[(arm, body)]] = 0
        self.holding[arm] = None
