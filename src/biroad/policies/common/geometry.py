"""Tensor geometry shared by the policies: point clouds, rotation parametrisations, FPS, and the per-observation
cache a training keeps such sampled results in."""

from __future__ import annotations

import hashlib
from collections.abc import Callable

import roma
import torch


def depth_to_pcd(
    depth: torch.Tensor, intrinsics: torch.Tensor, extrinsics: torch.Tensor, stride: int = 1
) -> torch.Tensor:
    """World points ``(B, ncam, 3, H, W)`` from ``depth`` ``(B, ncam, H, W)`` (metres), ``intrinsics``
    ``(B, ncam, 3, 3)`` and camera-to-world ``extrinsics`` ``(B, ncam, 4, 4)`` (OpenCV axes); the
    convention of ``biroad.sim.render``. ``stride > 1`` gives only the centre pixel of each ``stride x stride``
    patch, ``(B, ncam, 3, H / stride, W / stride)``: the same values as ``pcd[..., s//2::s, s//2::s]``, without
    computing the rest."""
    off = stride // 2
    depth = depth[..., off::stride, off::stride]
    h, w = depth.shape[-2:]
    u = torch.arange(w, device=depth.device, dtype=depth.dtype) * stride + off
    v = torch.arange(h, device=depth.device, dtype=depth.dtype) * stride + off
    fx, fy = intrinsics[..., 0, 0, None, None], intrinsics[..., 1, 1, None, None]  # (B, ncam, 1, 1)
    cx, cy = intrinsics[..., 0, 2, None, None], intrinsics[..., 1, 2, None, None]
    x = (u.view(1, 1, 1, w) - cx) / fx * depth
    y = (v.view(1, 1, h, 1) - cy) / fy * depth
    cam = torch.stack([x, y, depth], dim=2)  # (B, ncam, 3, H, W)
    rot, trans = extrinsics[..., :3, :3], extrinsics[..., :3, 3]
    return torch.einsum("bnij,bnjhw->bnihw", rot, cam) + trans[..., None, None]


def quat_to_6d(quat_xyzw: torch.Tensor) -> torch.Tensor:
    """The continuous 6D rotation representation (first two matrix columns) of unit quaternions."""
    m = roma.unitquat_to_rotmat(roma.quat_normalize(quat_xyzw))  # (..., 3, 3)
    return torch.cat([m[..., :, 0], m[..., :, 1]], dim=-1)


def sixd_to_quat(sixd: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (xyzw, w >= 0) of 6D rotations (Gram-Schmidt on the two columns)."""
    cols = torch.stack([sixd[..., :3], sixd[..., 3:6]], dim=-1)  # (..., 3, 2)
    q = roma.rotmat_to_unitquat(roma.special_gramschmidt(cols, epsilon=1e-6))
    return torch.where(q[..., 3:] < 0, -q, q)


def farthest_point_sampling(points: torch.Tensor, k: int) -> torch.Tensor:
    """Indices ``(B, k)`` of ``k`` farthest-point samples of ``points`` ``(B, N, 3)``.

    Deterministic (starts from the point nearest the cloud's centroid); batched, no Python loop over
    the batch (one over ``k``).
    """
    b, n, _ = points.shape
    if k >= n:
        return torch.arange(n, device=points.device).expand(b, n)
    idx = torch.empty(b, k, dtype=torch.long, device=points.device)
    centroid = points.mean(dim=1, keepdim=True)
    current = (points - centroid).square().sum(-1).argmin(dim=1)  # (B,)
    dist = torch.full((b, n), float("inf"), device=points.device, dtype=points.dtype)
    rows = torch.arange(b, device=points.device)
    for i in range(k):
        idx[:, i] = current
        d = (points - points[rows, current][:, None]).square().sum(-1)
        dist = torch.minimum(dist, d)
        current = dist.argmax(dim=1)
    return idx


class PerObservationCache:
    """What a function of an observation's fixed inputs gave, kept for the next time the same observation comes
    (a training sees every row once an epoch), keyed by the bytes of those inputs, up to ``limit_mb``.

    ``cache(fn, a, b, extra=...)`` returns ``fn(a, b)`` for a batch: rows seen before from the cache, the others
    computed together (``fn`` must treat rows independently, as farthest-point sampling does) and kept while there
    is room. An augmented observation has other bytes, so its own entry. Not part of a model's weights.
    """

    def __init__(self, limit_mb: int) -> None:
        self.limit = limit_mb * 2**20
        self.used = 0
        self.entries: dict[bytes, torch.Tensor] = {}

    def __len__(self) -> int:
        return len(self.entries)

    def __call__(self, fn: Callable[..., torch.Tensor], *inputs: torch.Tensor, extra: bytes = b"") -> torch.Tensor:
        rows = [t.detach().cpu().numpy() for t in inputs]
        keys = [
            hashlib.blake2b(b"".join(r[i].tobytes() for r in rows) + extra, digest_size=16).digest()
            for i in range(inputs[0].shape[0])
        ]
        todo = [i for i, k in enumerate(keys) if k not in self.entries]
        fresh: dict[int, torch.Tensor] = {}
        if todo:
            fresh = dict(zip(todo, fn(*(t[todo] for t in inputs)), strict=True))
            for i, out in fresh.items():
                size = out.numel() * out.element_size()
                if keys[i] not in self.entries and self.used + size <= self.limit:
                    self.entries[keys[i]] = out.clone()
                    self.used += size
        return torch.stack([fresh[i] if i in fresh else self.entries[k] for i, k in enumerate(keys)])
