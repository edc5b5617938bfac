"""A policy server for robots and other simulators: a websocket speaking openpi's protocol.

``biroad serve RUN --port 8000`` loads a checkpoint and answers, so openpi's ``WebsocketClientPolicy``
(``pip install openpi-client``) drives a biroad policy as it drives a π0::

    from openpi_client.websocket_client_policy import WebsocketClientPolicy
    client = WebsocketClientPolicy("127.0.0.1", 8000)
    client.get_server_metadata()        # the policy, its cameras, image size, history, action horizon
    out = client.infer({"rgb": ..., "depth": ..., "intrinsics": ..., "extrinsics": ..., "proprio": ...,
                        "instruction": "hand the item over to the other arm", "reset": True})
    out["actions"]                      # (K, 2, 8): the next K keyposes, per arm xyz, quaternion xyzw, gripper

The protocol is openpi's: on connecting the server sends its metadata; then every message from the client is one
observation packed with msgpack (numpy arrays as openpi's ``msgpack_numpy`` packs them) and the reply is a packed
dict; an observation that cannot be used gets a text message naming the problem (the client raises it) and the
connection stays open. An observation holds the arrays of ``biroad.sim``'s environment for the policy's cameras
(``rgb`` ``(ncam, 3, H, W)`` uint8, ``depth`` ``(ncam, H, W)``, ``intrinsics``, ``extrinsics``), ``proprio``
``(2, 8)`` (the server keeps the history of a connection's episode; ``reset: True`` starts an episode) or
``proprio_history`` ``(n, 2, 8)``, and ``instruction``. Optional ``seed`` and ``step`` seed the flow's noise as
``biroad eval`` does, so an evaluation episode played through the server is the evaluation's to the bit.
The reply: ``actions`` ``(K, 2, 8)`` (a chunk, as π0's; a client sends each keypose or only the first) and
``server_ms``, the time the policy took.
"""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Mapping
from typing import Any

import numpy as np

from biroad import constants as C

__all__ = ["PolicyServer", "pack", "unpack"]

REQUIRED = (C.RGB, C.DEPTH, C.INTRINSICS, C.EXTRINSICS)


def _pack_array(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in ("V", "O", "c"):
            raise ValueError(f"cannot send arrays of dtype {obj.dtype}")
        return {b"__ndarray__": True, b"data": obj.tobytes(), b"dtype": obj.dtype.str, b"shape": obj.shape}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def _unpack_array(obj: dict) -> Any:
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=obj[b"shape"])
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def pack(obj: Any) -> bytes:
    """msgpack with numpy arrays, as openpi's ``msgpack_numpy`` (never pickle)."""
    import msgpack

    return msgpack.packb(obj, default=_pack_array)


def unpack(data: bytes) -> Any:
    import msgpack

    return msgpack.unpackb(data, object_hook=_unpack_array)


class PolicyServer:
    """Serves one policy on ``host:port`` (port 0: a free one, ``self.port`` after ``start``).

    ``serve_forever()`` blocks (``biroad serve``); ``start()`` serves from a thread and ``stop()`` ends it. With
    ``max_requests`` the server stops by itself after answering that many observations (tests, one-off runs).
    """

    def __init__(
        self,
        policy: Any,
        *,
        host: str = "127.0.0.1",
        port: int = 8000,
        max_requests: int | None = None,
        metadata: Mapping[str, Any] | None = None,
    ) -> None:
        from websockets.sync.server import serve

        self.policy = policy.eval()
        self.max_requests = max_requests
        self.requests = 0
        self._lock = threading.Lock()  # one prediction at a time: the policy is not shared across threads
        spec = policy.data_spec
        self.metadata = {
            "server": "biroad",
            "policy": policy.name,
            "cameras": list(spec.cameras),
            "image_size": spec.image_size,
            "nhist": spec.nhist,
            "action_horizon": spec.action_horizon,
            "action": "per arm (left, right): x, y, z, qx, qy, qz, qw, gripper_open; world frame, metres",
            **dict(metadata or {}),
        }
        self._server = serve(self._handle, host, port, compression=None, max_size=None)
        self.port = self._server.socket.getsockname()[1]
        self._thread: threading.Thread | None = None

    # -- serving --------------------------------------------------------------------------------------

    def serve_forever(self) -> None:
        self._server.serve_forever()

    def start(self) -> PolicyServer:
        self._thread = threading.Thread(target=self.serve_forever, name="biroad-serve", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._server.shutdown()
        if self._thread is not None:
            self._thread.join(timeout=10)

    def _handle(self, connection: Any) -> None:
        """One client: the metadata, then one reply per observation, until it goes or the server stops."""
        history: list[np.ndarray] = []
        connection.send(pack(self.metadata))
        for message in connection:  # ends when the client closes the connection
            try:
                if isinstance(message, str):
                    raise ValueError("expected a msgpack-packed observation (bytes), got text")
                reply = self._answer(unpack(message), history)
            except Exception as err:  # an observation that cannot be used: say why, keep serving
                connection.send(f"biroad server: {type(err).__name__}: {err}\n{traceback.format_exc(limit=3)}")
            else:
                connection.send(pack(reply))
            self.requests += 1
            if self.max_requests is not None and self.requests >= self.max_requests:
                threading.Thread(target=self._server.shutdown, daemon=True).start()
                return

    # -- one observation ------------------------------------------------------------------------------

    def _answer(self, obs: Any, history: list[np.ndarray]) -> dict[str, Any]:
        import torch

        from biroad.eval.rollout import policy_batch

        if not isinstance(obs, dict):
            raise ValueError(f"expected a dict observation, got {type(obs).__name__}")
        spec = self.policy.data_spec
        missing = [k for k in (*REQUIRED, "instruction") if k not in obs]
        if missing or (C.PROPRIO not in obs and "proprio_history" not in obs):
            raise ValueError(f"the observation lacks {missing or ['proprio']} (it has {sorted(obs)})")
        n, h = len(spec.cameras), spec.image_size
        want = {C.RGB: (n, 3, h, h), C.DEPTH: (n, h, h), C.INTRINSICS: (n, 3, 3), C.EXTRINSICS: (n, 4, 4)}
        for key, shape in want.items():
            arr = np.asarray(obs[key])
            if arr.shape != shape:
                raise ValueError(f"{key} must be {shape} for cameras {list(spec.cameras)}, got {arr.shape}")
        if np.asarray(obs[C.RGB]).dtype != np.uint8:
            raise ValueError(f"rgb must be uint8, got {np.asarray(obs[C.RGB]).dtype}")
        if not isinstance(obs["instruction"], str):
            raise ValueError("instruction must be a string")
        arrays = {k: np.array(obs[k], dtype=np.uint8 if k == C.RGB else np.float32) for k in want}  # writable copies
        if "proprio_history" in obs:
            past = np.array(obs["proprio_history"], dtype=np.float32)
            if past.ndim != 3 or past.shape[1:] != (2, 8):
                raise ValueError(f"proprio_history must be (n, 2, 8), got {past.shape}")
            past = list(past)
        else:
            now = np.array(obs[C.PROPRIO], dtype=np.float32)
            if now.shape != (2, 8):
                raise ValueError(f"proprio must be (2, 8), got {now.shape}")
            if obs.get("reset") or not history:
                history[:] = [now] * spec.nhist  # as an evaluation episode starts
            else:
                history.append(now)
                del history[: -spec.nhist]
            past = list(history)
        for v in arrays.values():
            if not np.isfinite(v).all():
                raise ValueError("the observation holds NaN or infinite values")
        seed, step = obs.get("seed"), obs.get("step")
        generator = torch.Generator().manual_seed(int(seed) * 1000 + int(step)) if seed is not None else None
        batch = policy_batch(arrays, [np.ascontiguousarray(p) for p in past], obs["instruction"], spec.nhist)
        with self._lock:
            t0 = time.perf_counter()
            actions = self.policy.predict(batch, generator=generator)[0].double().numpy()  # (K, 2, 8)
            ms = 1e3 * (time.perf_counter() - t0)
        return {"actions": actions, "server_ms": ms}
