"""Data-level baselines of the paper and an exact mirror augmentation, on one sample (numpy).

A sample is a dict with (a subset of) the row arrays of a store: ``rgb`` ``(ncam, 3, H, W)``,
``depth`` ``(ncam, H, W)``, ``intrinsics`` ``(ncam, 3, 3)``, ``extrinsics`` ``(ncam, 4, 4)``,
``proprio`` ``(nhist, 2, 8)``, ``action`` ``(1, 2, 8)``, ``role_config`` and ``roles`` ``(2,)``.

* ``swap_arms`` — the paper's arm-swap augmentation: exchange the left and right arm's
  proprioception, target actions and wrist-camera observations (nothing else changes, so the sample
  is not physically consistent: that is the baseline as published).
* ``mirror`` — reflect the whole sample about the workcell's symmetry plane y = 0: every camera image
  is flipped left-right and paired cameras swap (``over_shoulder_left`` <-> ``over_shoulder_right``,
  ``wrist_left`` <-> ``wrist_right``); poses are reflected (y -> -y, quaternion ``(x, y, z, w) ->
  (-x, y, -z, w)``) and the arms swap. Every camera of the workcell lies on a plane of its mount's
  mirror symmetry with its image x axis normal to that plane, so a flipped image *is* the image the
  mirrored camera takes of the mirrored scene: a mirrored base sample is a reversed-configuration
  sample (tested against the simulator).

Both are involutions: applying one twice gives the sample back.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from biroad import constants as C
from biroad.sim.geometry import canonical_quat

_MIRROR_PARTNER = {
    C.FRONT: C.FRONT,
    C.OVERHEAD: C.OVERHEAD,
    C.OVER_SHOULDER_LEFT: C.OVER_SHOULDER_RIGHT,
    C.OVER_SHOULDER_RIGHT: C.OVER_SHOULDER_LEFT,
    C.WRIST_LEFT: C.WRIST_RIGHT,
    C.WRIST_RIGHT: C.WRIST_LEFT,
}
_IMAGE_KEYS = ("rgb", "depth", "intrinsics", "extrinsics")
_FLIP_X = np.diag([-1.0, 1.0, 1.0])  # OpenCV camera x axis
_M = np.diag([1.0, -1.0, 1.0])  # world reflection about y = 0


def _camera_permutation(cameras: Sequence[str], partner: dict[str, str]) -> np.ndarray:
    missing = [c for c in cameras if partner[c] not in cameras]
    if missing:
        raise ValueError(
            f"cameras {missing} have no partner among {list(cameras)}; the augmentation needs "
            f"{[partner[c] for c in missing]} as well"
        )
    return np.array([list(cameras).index(partner[c]) for c in cameras])


def _swap_arm_axis(x: np.ndarray) -> np.ndarray:
    return x[..., ::-1, :].copy()  # (..., 2, 8)


def swap_arms(sample: dict[str, Any], cameras: Sequence[str]) -> dict[str, Any]:
    """The paper's arm-swap augmentation (see the module docstring)."""
    wrist = {C.WRIST_LEFT: C.WRIST_RIGHT, C.WRIST_RIGHT: C.WRIST_LEFT}
    partner = {c: wrist.get(c, c) for c in cameras}
    perm = _camera_permutation(cameras, partner)
    out = dict(sample)
    for key in _IMAGE_KEYS:
        if key in sample:
            out[key] = sample[key][perm]
    for key in ("proprio", "action"):
        if key in sample:
            out[key] = _swap_arm_axis(sample[key])
    if "roles" in sample:
        out["roles"] = sample["roles"][::-1].copy()
    return out


def mirror_poses(x: np.ndarray) -> np.ndarray:
    """Reflect keyposes ``(..., 2, 8)`` about y = 0 and swap the arms."""
    y = _swap_arm_axis(x)
    y[..., 1] *= -1.0  # position y
    y[..., 3] *= -1.0  # quaternion x
    y[..., 5] *= -1.0  # quaternion z
    y[..., 3:7] = canonical_quat(y[..., 3:7])  # the sign convention of the simulator's proprio
    return y


def mirror(sample: dict[str, Any], cameras: Sequence[str]) -> dict[str, Any]:
    """Reflect the whole sample about y = 0 (see the module docstring)."""
    perm = _camera_permutation(cameras, _MIRROR_PARTNER)
    out = dict(sample)
    if "rgb" in sample:
        out["rgb"] = sample["rgb"][perm][..., ::-1].copy()
    if "depth" in sample:
        out["depth"] = sample["depth"][perm][..., ::-1].copy()
    if "intrinsics" in sample:
        k = sample["intrinsics"][perm].copy()
        w = sample["rgb"].shape[-1] if "rgb" in sample else sample["depth"].shape[-1]
        k[:, 0, 2] = (w - 1) - k[:, 0, 2]  # the principal point flips with the image
        out["intrinsics"] = k
    if "extrinsics" in sample:
        e = sample["extrinsics"][perm].astype(np.float64)
        m = np.empty_like(e)
        m[:, :3, :3] = _M @ e[:, :3, :3] @ _FLIP_X
        m[:, :3, 3] = e[:, :3, 3] @ _M.T
        m[:, 3] = e[:, 3]
        out["extrinsics"] = m.astype(sample["extrinsics"].dtype)
    for key in ("proprio", "action"):
        if key in sample:
            out[key] = mirror_poses(sample[key])
    if "roles" in sample:
        out["roles"] = sample["roles"][::-1].copy()
    if "role_config" in sample:
        rc = np.asarray(sample["role_config"])
        out["role_config"] = np.asarray(1 - rc, dtype=rc.dtype)[()]  # a scalar stays a scalar (the collate)
    return out
