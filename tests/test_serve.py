"""The policy server: openpi's own client plays an evaluation episode through it."""

from __future__ import annotations

import numpy as np
import pytest

from biroad import sim
from biroad.data import eval_episodes
from biroad.policies.checkpoint import load_policy

openpi_client = pytest.importorskip("openpi_client.websocket_client_policy", reason="setup.sh installs openpi-client")
# openpi's client connects without a context manager, which websockets >= 14 warns about (its code, not ours)
pytestmark = pytest.mark.filterwarnings("ignore:connect\\(\\) must be used as a context manager:DeprecationWarning")


@pytest.fixture
def served(tiny_run):
    from biroad.serve import PolicyServer

    server = PolicyServer(load_policy(tiny_run), port=0, max_requests=200).start()
    yield server
    server.stop()


def test_openpi_client_plays_an_evaluation_episode_as_biroad_eval_does(served, tiny_run, monkeypatch):
    import biroad.eval.rollout as ro

    task, rc = "handover", "reversed"
    seed = eval_episodes(task, rc, 1)[0]
    sent: list[np.ndarray] = []  # the keyposes the evaluation sends
    real = ro.predict_keypose
    monkeypatch.setattr(ro, "predict_keypose", lambda *a: sent.append(real(*a)) or sent[-1])
    policy = load_policy(tiny_run)
    runner = ro.EpisodeRunner(policy.eval(), max_steps=4)
    record = runner.run(task, rc, seed)
    runner.close()

    client = openpi_client.WebsocketClientPolicy("127.0.0.1", served.port)
    meta = client.get_server_metadata()
    assert meta["policy"] == "flow_actor" and meta["cameras"] == list(policy.cameras) and meta["action_horizon"] == 1
    env = sim.make(task, role_config=rc, cameras=policy.cameras, image_size=policy.image_size, max_steps=4)
    obs, info = env.reset(seed=seed)
    served_keyposes, steps = [], 0
    for step in range(4):
        keys = ("rgb", "depth", "intrinsics", "extrinsics", "proprio")
        out = client.infer({**{k: obs[k] for k in keys}, "instruction": env.instruction, "seed": seed, "step": step})
        assert out["actions"].shape == (1, 2, 8) and out["server_ms"] > 0
        served_keyposes.append(out["actions"][0])
        obs, _, terminated, truncated, info = env.step(out["actions"][0])
        steps = step + 1
        if terminated or truncated:
            break
    env.close()
    assert (steps, info["success"], info["failure_reason"]) == (
        record["steps"],
        record["success"],
        record["failure_reason"],
    )
    np.testing.assert_array_equal(np.stack(served_keyposes), np.stack(sent))  # the evaluation's, to the bit


def test_a_bad_observation_gets_an_error_reply_and_the_server_goes_on(served, tiny_run):
    client = openpi_client.WebsocketClientPolicy("127.0.0.1", served.port)
    meta = client.get_server_metadata()
    n, h = len(meta["cameras"]), meta["image_size"]
    good = {
        "rgb": np.zeros((n, 3, h, h), np.uint8),
        "depth": np.ones((n, h, h), np.float32),
        "intrinsics": np.tile(np.eye(3, dtype=np.float32), (n, 1, 1)),
        "extrinsics": np.tile(np.eye(4, dtype=np.float32), (n, 1, 1)),
        "proprio": np.zeros((2, 8), np.float32),
        "instruction": "hand the item over to the other arm",
    }
    for bad, message in (
        ({**good, "rgb": good["rgb"][:1]}, r"rgb must be \(3, 3, 32, 32\)"),
        ({k: v for k, v in good.items() if k != "depth"}, r"lacks \['depth'\]"),
        ({**good, "proprio": np.zeros(3)}, r"proprio must be \(2, 8\)"),
        ({**good, "depth": np.full((n, h, h), np.nan, np.float32)}, "NaN"),
    ):
        with pytest.raises(RuntimeError, match=message):
            client.infer(bad)
    assert client.infer(good)["actions"].shape == (1, 2, 8)  # the connection and the server are still up
    # a second client at the same time gets its own history
    other = openpi_client.WebsocketClientPolicy("127.0.0.1", served.port)
    assert other.infer({**good, "reset": True})["actions"].shape == (1, 2, 8)


def test_the_server_stops_by_itself_after_max_requests(tiny_run):
    from biroad.serve import PolicyServer, pack

    server = PolicyServer(load_policy(tiny_run), port=0, max_requests=1).start()
    client = openpi_client.WebsocketClientPolicy("127.0.0.1", server.port)
    with pytest.raises(RuntimeError, match="expected a dict observation"):
        client.infer([1, 2])  # one request, refused: the limit is reached all the same
    server._thread.join(timeout=10)
    assert not server._thread.is_alive()
    assert pack({"a": np.arange(3)})  # the packer refuses nothing it should send
