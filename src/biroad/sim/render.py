"""Headless RGB-D rendering and point clouds.

One offscreen OpenGL context per renderer (EGL by default; ``MUJOCO_GL=osmesa`` for the software
fallback), RGB and depth read from a single render pass per camera.

Conventions of the returned arrays:

* ``rgb`` ``(3, H, W)`` uint8, row 0 at the top of the image;
* ``depth`` ``(H, W)`` float32, z-depth in metres along the optical axis;
* ``intrinsics`` ``(3, 3)``: pinhole ``K`` for integer pixel coordinates ``u`` (column, rightwards)
  and ``v`` (row, downwards): a point at camera coordinates ``(x, y, z)`` (OpenCV axes: x right,
  y down, z forward) lands at ``u = fx x / z + cx``, ``v = fy y / z + cy``;
* ``extrinsics`` ``(4, 4)``: camera-to-world transform of that OpenCV camera frame;
* ``pcd`` ``(3, H, W)``: the world point seen at each pixel, ``R (depth K^-1 [u, v, 1]) + t``.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import weakref

import mujoco
import numpy as np

_CV_FROM_GL = np.diag([1.0, -1.0, -1.0])  # MuJoCo/OpenGL camera axes (y up, looking along -z) -> OpenCV
_LIVE: weakref.WeakSet = weakref.WeakSet()  # renderers to free before the interpreter shuts down
_ATEXIT = [False]


def _close_all() -> None:
    for renderer in list(_LIVE):
        with contextlib.suppress(Exception):
            renderer.close()


def _register_close_at_exit() -> None:
    # atexit runs last-registered first: registering after the GL backend was imported (which
    # registers its own clean-up) frees our contexts while the display is still there
    if not _ATEXIT[0]:
        atexit.register(_close_all)
        _ATEXIT[0] = True


def _gl_context_class():
    backend = os.environ.get("MUJOCO_GL", "egl").lower().strip() or "egl"
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    elif backend in ("glfw", "glx"):
        from mujoco.glfw import GLContext
    else:
        raise RuntimeError(f"MUJOCO_GL={backend!r}: expected egl (default), osmesa or glfw")
    return GLContext


def camera_intrinsics(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """``K`` (3, 3) of a MuJoCo camera with vertical field of view ``fovy_deg`` (square pixels)."""
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def camera_extrinsics(data: mujoco.MjData, cam_id: int) -> np.ndarray:
    """Camera-to-world (4, 4) of the OpenCV-convention frame of camera ``cam_id``."""
    out = np.eye(4)
    out[:3, :3] = data.cam_xmat[cam_id].reshape(3, 3) @ _CV_FROM_GL
    out[:3, 3] = data.cam_xpos[cam_id]
    return out


def depth_to_points(depth: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray) -> np.ndarray:
    """World points ``(3, H, W)`` seen at each pixel of a depth image ``(H, W)``."""
    h, w = depth.shape
    u = np.arange(w, dtype=np.float64)
    v = np.arange(h, dtype=np.float64)
    x = (u[None, :] - intrinsics[0, 2]) / intrinsics[0, 0] * depth  # (H, W)
    y = (v[:, None] - intrinsics[1, 2]) / intrinsics[1, 1] * depth
    cam = np.stack([x, y, depth.astype(np.float64)])  # (3, H, W)
    return np.einsum("ij,jhw->ihw", extrinsics[:3, :3], cam) + extrinsics[:3, 3, None, None]


class Renderer:
    """Renders RGB and depth of fixed cameras of one model, headless."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(
                f"image size {width}x{height} exceeds the model's offscreen buffer "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}"
            )
        self.model = model
        self.width, self.height = width, height
        self._gl = _gl_context_class()(width, height)
        _register_close_at_exit()
        self._gl.make_current()
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        self._opt = mujoco.MjvOption()
        self._pert = mujoco.MjvPerturb()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        # reversed z (1 at the near plane, 0 at the far plane): better precision far from the camera
        self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._depth = np.empty((height, width), dtype=np.float32)
        near = model.vis.map.znear * model.stat.extent
        far = model.vis.map.zfar * model.stat.extent
        # OpenGL perspective terms, mapped to MuJoCo's reversed-z depth buffer
        c = -(far + near) / (far - near)
        d = -(2.0 * far * near) / (far - near)
        self._c, self._d = -0.5 * c - 0.5, -0.5 * d
        self._intrinsics = {i: camera_intrinsics(float(model.cam_fovy[i]), width, height) for i in range(model.ncam)}
        _LIVE.add(self)

    def intrinsics(self, cam_id: int) -> np.ndarray:
        return self._intrinsics[cam_id].copy()

    def render(self, data: mujoco.MjData, cam_id: int) -> tuple[np.ndarray, np.ndarray]:
        """``rgb`` (3, H, W) uint8 and ``depth`` (H, W) float32 metres of camera ``cam_id``."""
        self._gl.make_current()
        self._cam.fixedcamid = cam_id
        mujoco.mjv_updateScene(
            self.model, data, self._opt, self._pert, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        mujoco.mjr_render(self._rect, self._scene, self._con)
        mujoco.mjr_readPixels(self._rgb, self._depth, self._rect, self._con)
        rgb = np.ascontiguousarray(self._rgb[::-1].transpose(2, 0, 1))
        z = self._depth[::-1].astype(np.float64)
        depth = (self._d / (z + self._c)).astype(np.float32)
        return rgb, depth

    def close(self) -> None:
        """Free the GL resources (with this renderer's context current)."""
        if self._gl is None:
            return
        self._gl.make_current()
        self._con.free()
        self._gl.free()
        self._gl = None

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # interpreter shutdown: the GL library may be gone already
            self.close()
