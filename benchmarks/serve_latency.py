"""Round-trip latency of ``biroad serve`` per keypose, against the policy's own prediction time, in one run.

Serves an untrained policy of the chosen preset on 127.0.0.1 and sends it evaluation-sized observations (3
cameras at 128 x 128) through openpi's ``WebsocketClientPolicy``; prints the medians of the round trip, of the
time the policy took (the server's ``server_ms``) and of a local ``predict`` call, and the packed size.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/serve_latency.py [--policy flow_actor] [--preset cpu] [--n 30]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", default="flow_actor")
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--n", type=int, default=30)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    from biroad.eval.rollout import policy_batch
    from biroad.policies import make_policy
    from biroad.serve import PolicyServer, pack

    instruction = "hand the item over to the other arm"
    policy = make_policy(args.policy, args.preset, instructions=(instruction,))
    policy.fit_normalizer({"pos_min": torch.tensor([0.2, -0.5, 0.75]), "pos_max": torch.tensor([0.8, 0.5, 1.3])})
    policy.eval()
    n, h = len(policy.cameras), policy.image_size
    rng = np.random.default_rng(0)
    extr = np.tile(np.eye(4, dtype=np.float32), (n, 1, 1))
    extr[:, :3, 3] = [1.5, 0.0, 1.5]
    obs = {
        "rgb": rng.integers(0, 255, (n, 3, h, h), dtype=np.uint8),
        "depth": rng.uniform(0.8, 1.5, (n, h, h)).astype(np.float32),
        "intrinsics": np.tile(np.array([[h, 0, h / 2], [0, h, h / 2], [0, 0, 1]], np.float32), (n, 1, 1)),
        "extrinsics": extr,
        "proprio": np.tile(np.array([0.5, 0.2, 1.0, 1, 0, 0, 0, 1], np.float32), (2, 1)),
        "instruction": instruction,
    }
    server = PolicyServer(policy, port=0).start()
    client = WebsocketClientPolicy("127.0.0.1", server.port)
    trips, served, local = [], [], []
    for i in range(args.n + 2):
        t0 = time.perf_counter()
        out = client.infer({**obs, "reset": i == 0})
        if i >= 2:  # warm-up
            trips.append(1e3 * (time.perf_counter() - t0))
            served.append(out["server_ms"])
    batch = policy_batch(
        {k: obs[k] for k in ("rgb", "depth", "intrinsics", "extrinsics")},
        [obs["proprio"]] * 3,
        instruction,
        policy.nhist,
    )
    for _ in range(args.n):
        t0 = time.perf_counter()
        policy.predict(batch)
        local.append(1e3 * (time.perf_counter() - t0))
    server.stop()
    med = statistics.median
    print(
        f"{args.policy} {args.preset}, {n} cameras at {h}x{h}, {args.threads} thread(s), {args.n} keyposes: "
        f"round trip {med(trips):.1f} ms, the server's prediction {med(served):.1f} ms, a local predict "
        f"{med(local):.1f} ms; so the socket and packing add {med(trips) - med(served):.1f} ms; "
        f"an observation packs to {len(pack({k: v for k, v in obs.items()})) / 1e3:.0f} kB"
    )


if __name__ == "__main__":
    main()
