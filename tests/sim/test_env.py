"""The environment contract, keypose execution, grasping, cameras and point clouds."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from biroad import sim
from biroad.cli.main import main
from biroad.sim import constants as C
from biroad.sim.executor import validate_action
from biroad.sim.geometry import mat_to_quat, quat_to_mat, top_down
from biroad.sim.render import Renderer, camera_extrinsics, camera_intrinsics, depth_to_points
from biroad.sim.tasks.base import Task, register_task
from biroad.sim.workcell import Workcell, build_workcell


@pytest.fixture(scope="module")
def env():
    e = sim.make("handover", cameras=(C.FRONT, C.OVERHEAD), image_size=96)
    yield e
    e.close()


def _stay(env) -> np.ndarray:
    return np.stack([env.sim.cell.proprio(np.ones(2))[i].astype(np.float64) for i in (0, 1)])


# -- registry -----------------------------------------------------------------------------------


def test_unknown_task_lists_the_known_ones():
    with pytest.raises(KeyError, match="Did you mean 'handover'") as err:
        sim.make("handovr")
    assert "put_item_in_drawer" in str(err.value)


def test_duplicate_task_names_are_refused():
    with pytest.raises(ValueError, match="registered already"):

        @register_task("handover")
        class Again(Task):  # pragma: no cover - never built
            instruction = "x"
            roles = ("a", "b")


def test_bad_arguments_are_explained():
    with pytest.raises(ValueError, match="unknown camera"):
        sim.make("handover", cameras=("front", "left_eye"))
    with pytest.raises(ValueError, match="role configuration"):
        sim.make("handover", role_config="mirrored")
    with pytest.raises(ValueError, match="image_size"):
        sim.make("handover", image_size=4)


# -- episodes -----------------------------------------------------------------------------------


def test_step_before_reset_and_after_the_limit():
    e = sim.make("handover", cameras=(), max_steps=2)
    with pytest.raises(RuntimeError, match="reset"):
        e.step(np.zeros((2, 8)))
    e.reset(seed=0)
    stay = _stay(e)
    _, _, term, trunc, info = e.step(stay)
    assert not term and not trunc and info["failure_reason"] is None
    _, reward, term, trunc, info = e.step(stay)
    assert trunc and not term and reward == 0 and info["failure_reason"] == C.TIMEOUT
    with pytest.raises(RuntimeError, match="call reset"):
        e.step(stay)


def test_bad_actions_are_refused_with_a_clear_error(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 8\)"):
        env.step(np.zeros(16))
    bad = _stay(env)
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"non-finite value at \[1, 2\]"):
        env.step(bad)
    zero_q = _stay(env)
    zero_q[0, 3:7] = 0
    with pytest.raises(ValueError, match="quaternion"):
        validate_action(zero_q)


def test_unreachable_target_ends_the_step_without_an_exception(env):
    env.reset(seed=0)
    far = _stay(env)
    far[0, :3] = [1.6, 0.35, 0.9]  # 1.6 m in front of the left arm
    before = env.sim.cell.data.qpos.copy()
    _, reward, term, _, info = env.step(far)
    assert term and reward == 0 and info["failure_reason"] == C.UNREACHABLE
    assert "left arm" in info["failure_detail"]
    np.testing.assert_array_equal(env.sim.cell.data.qpos, before)  # nothing moved


def test_physics_blow_up_is_reported_as_unstable(env):
    env.reset(seed=0)
    env.sim.cell.data.qvel[env.sim.cell.arms[0].dof] = 1e4  # an absurd kick
    _, _, term, _, info = env.step(_stay(env))
    assert term and info["failure_reason"] == C.UNSTABLE


def test_keypose_is_reached_and_proprio_reports_it(env):
    env.reset(seed=0)
    target = _stay(env)
    target[0, :3] += [0.05, -0.05, -0.1]
    target[0, 3:7] = mat_to_quat(top_down(0.3))
    obs, *_ = env.step(target)
    np.testing.assert_allclose(obs[C.PROPRIO][0, :3], target[0, :3], atol=5e-3)
    q = obs[C.PROPRIO][0, 3:7].astype(np.float64)
    assert abs(q @ target[0, 3:7]) > 0.999


def test_grasp_attaches_and_release_drops():
    e = sim.make("handover", cameras=())
    e.reset(seed=3)
    expert = e.sim.task.expert(e.sim.view, e.sim.scene)
    for _ in range(3):  # pre-grasp, grasp, close
        e.step(e.sim.view.to_action(next(expert)))
    giver = e.sim.view.arm(0)
    item = e.sim.model.body("item").id
    assert e.sim.grasp.holding[giver] == item
    lift = _stay(e)
    lift[giver, 2] += 0.15
    lift[giver, 7] = 0.0
    z0 = e.sim.cell.data.xpos[item][2]
    e.step(lift)
    assert e.sim.cell.data.xpos[item][2] > z0 + 0.13  # it came along
    lift[giver, 7] = 1.0  # open
    e.step(lift)
    assert e.sim.grasp.holding[giver] is None
    assert e.sim.cell.data.xpos[item][2] < z0 + 0.02  # it fell back onto the table


# -- cameras ------------------------------------------------------------------------------------


def test_intrinsics_and_extrinsics_are_consistent(env):
    obs, _ = env.reset(seed=0)
    for i in range(len(env.cameras)):
        k, e = obs[C.INTRINSICS][i].astype(np.float64), obs[C.EXTRINSICS][i].astype(np.float64)
        np.testing.assert_allclose(e[:3, :3] @ e[:3, :3].T, np.eye(3), atol=1e-5)
        # project the point cloud back: every pixel lands on itself
        p = obs[C.PCD][i].reshape(3, -1).astype(np.float64)
        cam = e[:3, :3].T @ (p - e[:3, 3:4])
        uv = (k @ (cam / cam[2:3]))[:2]
        h = w = env.image_size
        vv, uu = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
        np.testing.assert_allclose(uv[0], uu.ravel(), atol=0.05)
        np.testing.assert_allclose(uv[1], vv.ravel(), atol=0.05)
        np.testing.assert_allclose(cam[2], obs[C.DEPTH][i].ravel(), rtol=1e-4)


def test_point_cloud_of_the_table_plane(env):
    obs, _ = env.reset(seed=0)
    pcd = obs[C.PCD][env.cameras.index(C.OVERHEAD)]
    # the far end of the table holds no object: every point there lies on the table top
    on_table = (pcd[0] > 0.90) & (pcd[0] < C.TABLE_X[1] - 0.02) & (np.abs(pcd[1]) < 0.5)
    assert on_table.sum() > 50
    np.testing.assert_allclose(pcd[2][on_table], C.TABLE_TOP_Z, atol=2e-3)


def test_point_cloud_of_a_known_box():
    spec = build_workcell()
    centre, half = np.array([0.55, -0.1, C.TABLE_TOP_Z + 0.06]), np.array([0.05, 0.04, 0.06])
    body = spec.worldbody.add_body(name="box", pos=list(centre), quat=[np.cos(0.2), 0, 0, np.sin(0.2)])
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half), rgba=[1, 0, 0, 1])
    model = spec.compile()
    cell = Workcell(model)
    cell.reset_robots()
    mujoco.mj_forward(model, cell.data)
    rot = cell.data.xmat[model.body("box").id].reshape(3, 3)
    renderer = Renderer(model, 128, 128)
    try:
        for cam in (C.FRONT, C.OVERHEAD, C.OVER_SHOULDER_RIGHT):
            cid = cell.camera_ids[cam]
            rgb, depth = renderer.render(cell.data, cid)
            k = camera_intrinsics(float(model.cam_fovy[cid]), 128, 128)
            np.testing.assert_allclose(k, renderer.intrinsics(cid))
            pts = depth_to_points(depth, k, camera_extrinsics(cell.data, cid)).reshape(3, -1)
            red = (rgb[0] > 150) & (rgb[1] < 60) & (rgb[2] < 60)  # pixels that see the red box
            assert red.sum() > 20, cam
            local = rot.T @ (pts[:, red.ravel()] - centre[:, None])  # box frame
            outside = np.abs(local) - half[:, None]
            # every red pixel's point lies on the box surface: inside the box by < 2 mm, on a face
            assert outside.max() < 2e-3, cam
            assert np.abs(outside.max(axis=0)).max() < 2e-3, cam
    finally:
        renderer.close()


def test_quaternion_helpers_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[3] >= 0 else -q
        np.testing.assert_allclose(mat_to_quat(quat_to_mat(q)), q, atol=1e-9)


# -- videos -------------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_sim_demo_writes_a_video(tmp_path, capsys, suffix):
    out = tmp_path / f"demo{suffix}"
    code = main(
        [
            "sim-demo",
            "handover",
            "--role-config",
            "reversed",
            "--seed",
            "3",
            "--out",
            str(out),
            "--size",
            "64",
            "--fps",
            "5",
        ]
    )
    assert code == 0 and out.stat().st_size > 1000
    assert "succeeded" in capsys.readouterr().out
    import imageio.v2 as imageio

    frames = imageio.mimread(out, memtest=False)
    assert len(frames) > 10 and frames[0].shape[:2] == (64, 64)
    # never overwritten silently
    assert main(["sim-demo", "handover", "--out", str(out), "--size", "64"]) == 2
    assert "exists" in capsys.readouterr().err


@pytest.mark.filterwarnings("ignore:.*Box observation space:UserWarning")
def test_passes_gymnasiums_env_checker():
    from gymnasium.utils.env_checker import check_env

    e = sim.make("pick_up_plate", image_size=32)
    check_env(e, skip_render_check=True)
    e.close()


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:.*Box observation space m:UserWarning")
@pytest.mark.parametrize("gym_id", sim.env_ids())
def test_every_gymnasium_id_makes_its_task_renders_and_passes_the_checker(gym_id):
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    env = gym.make(gym_id, render_mode="rgb_array", image_size=32, render_size=48)
    base = env.unwrapped
    assert isinstance(base, sim.BimanualEnv) and sim.env_id(base.task_name, base.role_config) == gym_id
    obs, _ = env.reset(seed=5)
    picture = env.render()
    assert picture.shape == (48, 48, 3) and picture.dtype == np.uint8 and picture.std() > 0
    direct = sim.make(base.task_name, role_config=base.role_config, image_size=32)
    np.testing.assert_array_equal(direct.reset(seed=5)[0]["rgb"], obs["rgb"])  # the same episode
    direct.close()
    check_env(base)  # the render check too
    env.close()


def test_gymnasium_ids_and_render_arguments():
    import gymnasium as gym

    assert sim.env_id("put_item_in_drawer", "reversed") == "biroad/PutItemInDrawer-reversed-v0"
    assert len(sim.env_ids()) == 2 * len(sim.list_tasks()) and set(sim.env_ids()) <= set(gym.registry)
    assert sim.register_envs() == sim.env_ids()  # registering again changes nothing
    with pytest.raises(ValueError, match="unknown role configuration"):
        sim.env_id("handover", "mirrored")
    with pytest.raises(ValueError, match="render_mode must be None or 'rgb_array'"):
        sim.make("handover", render_mode="human")
    env = sim.make("handover", image_size=32)
    env.reset(seed=0)
    assert env.render() is None  # no render mode, as gymnasium's
    env.close()
