"""Small rigid-body helpers (numpy only).

Public quaternions are ``xyzw`` (the keypose convention of PerAct2 / 3DFA); MuJoCo stores ``wxyz``.
The workcell is mirror-symmetric about the plane y = 0; ``MIRROR`` is that reflection.
"""

from __future__ import annotations

import numpy as np

MIRROR = np.diag([1.0, -1.0, 1.0])  # reflection about the plane y = 0


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def quat_to_mat(q_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``xyzw`` (normalised first)."""
    x, y, z, w = np.asarray(q_xyzw, dtype=np.float64) / np.linalg.norm(q_xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def mat_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternion ``xyzw`` of a rotation matrix, with w >= 0."""
    m = np.asarray(m, dtype=np.float64)
    t = np.trace(m)
    if t > 0:
        s = 2.0 * np.sqrt(1.0 + t)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return canonical_quat(q)


def canonical_quat(q: np.ndarray, eps: float = 1e-4) -> np.ndarray:
    """The sign of ``q`` (xyzw, ``(..., 4)``) with w > 0; within ``eps`` of a half turn (w = 0, where
    rounding noise would pick the sign: a top-down gripper is one), the largest of x, y, z positive."""
    q = np.array(q, dtype=np.float64, copy=True)
    flat = q.reshape(-1, 4)
    for row in flat:
        sign = np.sign(row[3]) if abs(row[3]) > eps else np.sign(row[np.argmax(np.abs(row[:3]))])
        row *= sign if sign != 0 else 1.0
    return flat.reshape(q.shape)


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def yaw_quat(angle: float) -> np.ndarray:
    """``xyzw`` quaternion of a rotation by ``angle`` about world z."""
    return np.array([0.0, 0.0, np.sin(angle / 2), np.cos(angle / 2)])


def mirror_pos(p: np.ndarray) -> np.ndarray:
    """Reflect points ``(..., 3)`` about the plane y = 0."""
    p = np.array(p, dtype=np.float64, copy=True)
    p[..., 1] *= -1.0
    return p


def mirror_rot(m: np.ndarray) -> np.ndarray:
    """The rotation that a reflection about y = 0 turns ``m`` into: ``M m M`` (still proper)."""
    return MIRROR @ np.asarray(m, dtype=np.float64) @ MIRROR


def mirror_quat(q_xyzw: np.ndarray) -> np.ndarray:
    """``mirror_rot`` on an ``xyzw`` quaternion: ``(x, y, z, w) -> (-x, y, -z, w)``."""
    q = np.array(q_xyzw, dtype=np.float64, copy=True)
    q[..., 0] *= -1.0
    q[..., 2] *= -1.0
    return q


def look_at_axes(pos: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """MuJoCo camera ``xyaxes`` (x right, y up; the camera looks along its -z) aiming at ``target``."""
    f = np.asarray(target, dtype=np.float64) - np.asarray(pos, dtype=np.float64)
    f /= np.linalg.norm(f)
    right = np.cross(f, up)
    if np.linalg.norm(right) < 1e-8:  # looking straight along ``up``: pick any right vector
        right = np.cross(f, (1.0, 0.0, 0.0))
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, f)
    return np.concatenate([right, cam_up])


def axes_to_quat_wxyz(xyaxes: np.ndarray) -> np.ndarray:
    """MuJoCo ``wxyz`` quaternion of a frame given by its x and y axes."""
    x = np.asarray(xyaxes[:3], dtype=np.float64)
    y = np.asarray(xyaxes[3:], dtype=np.float64)
    z = np.cross(x, y)
    return xyzw_to_wxyz(mat_to_quat(np.stack([x, y, z], axis=1)))


def rotation_angle(m_a: np.ndarray, m_b: np.ndarray) -> float:
    """Angle (radians) of the rotation between two rotation matrices."""
    c = (np.trace(np.asarray(m_a).T @ np.asarray(m_b)) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    """Spherical interpolation between ``xyzw`` quaternions (shortest arc)."""
    q0 = np.asarray(q0, dtype=np.float64) / np.linalg.norm(q0)
    q1 = np.asarray(q1, dtype=np.float64) / np.linalg.norm(q1)
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + t * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(d)
    return (np.sin((1 - t) * theta) * q0 + np.sin(t * theta) * q1) / np.sin(theta)


def gripper_rot(approach: np.ndarray, fingers: np.ndarray) -> np.ndarray:
    """Rotation of a gripper whose TCP points along ``approach`` (hand z) with the fingers opening
    along ``fingers`` (hand y; made orthogonal to ``approach``)."""
    z = np.asarray(approach, dtype=np.float64)
    z = z / np.linalg.norm(z)
    y = np.asarray(fingers, dtype=np.float64)
    y = y - np.dot(y, z) * z
    y = y / np.linalg.norm(y)
    return np.stack([np.cross(y, z), y, z], axis=1)


def top_down(yaw: float = 0.0) -> np.ndarray:
    """A gripper pointing straight down, turned by ``yaw`` about world z.

    At ``yaw = 0`` the hand's x axis points along world +x and the fingers open along world y, which
    is the Panda's posture at home.
    """
    return rot_z(yaw) @ rot_x(np.pi)
