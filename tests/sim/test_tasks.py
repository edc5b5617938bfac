"""Every registered task x configuration: builds, resets deterministically, the expert succeeds,
observations have the documented shapes, roles flip, reversed scenes mirror base scenes."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from biroad import sim
from biroad.sim import constants as C
from biroad.sim.env import BimanualSim, episode_rng
from biroad.sim.geometry import mat_to_quat, mirror_pos, mirror_quat

TASKS = sim.list_tasks()
CASES = [(t, c) for t in TASKS for c in C.ROLE_CONFIGS]
EXPERT_SEEDS = (0, 1, 2)
RETRY_ROOM = 8  # keyposes of the evaluation's limit that no expert needs


def test_part_one_tasks_are_registered():
    assert {"handover", "put_item_in_drawer", "pick_up_plate"} <= set(TASKS)


@pytest.fixture(scope="module")
def envs():
    made: dict[tuple[str, str], sim.BimanualEnv] = {}

    def get(task: str, cfg: str) -> sim.BimanualEnv:
        if (task, cfg) not in made:
            made[(task, cfg)] = sim.make(task, role_config=cfg, image_size=64)
        return made[(task, cfg)]

    yield get
    for env in made.values():
        env.close()


@pytest.mark.parametrize(("task", "cfg"), CASES)
def test_observation_shapes_and_dtypes(envs, task, cfg):
    env = envs(task, cfg)
    obs, info = env.reset(seed=5)
    n, h = len(C.DEFAULT_CAMERAS), 64
    expected = {
        C.RGB: ((n, 3, h, h), np.uint8),
        C.DEPTH: ((n, h, h), np.float32),
        C.PCD: ((n, 3, h, h), np.float32),
        C.INTRINSICS: ((n, 3, 3), np.float32),
        C.EXTRINSICS: ((n, 4, 4), np.float32),
        C.PROPRIO: ((2, 8), np.float32),
        C.STATE: ((len(env.state_names),), np.float32),
    }
    assert set(obs) == set(expected)
    for key, (shape, dtype) in expected.items():
        assert obs[key].shape == shape, key
        assert obs[key].dtype == dtype, key
        assert np.isfinite(obs[key]).all(), key
    assert env.observation_space.contains(obs)
    assert obs[C.RGB].std() > 5  # the images show something
    assert (obs[C.DEPTH] > 0.01).all()
    # proprio: unit quaternions, grippers open at the start
    np.testing.assert_allclose(np.linalg.norm(obs[C.PROPRIO][:, 3:7], axis=1), 1.0, atol=1e-5)
    assert (obs[C.PROPRIO][:, 7] == 1).all()
    assert info["instruction"] == env.sim.task.instruction and info["seed"] == 5


@pytest.mark.parametrize(("task", "cfg"), CASES)
def test_reset_is_deterministic(task, cfg, envs):
    env = envs(task, cfg)
    a, _ = env.reset(seed=11)
    other = sim.make(task, role_config=cfg, image_size=64)  # a fresh simulator
    b, _ = other.reset(seed=11)
    other.close()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    c, _ = env.reset(seed=12)
    assert not np.array_equal(a[C.STATE], c[C.STATE])


@pytest.mark.slow
@pytest.mark.parametrize(("task", "cfg"), CASES)
def test_expert_succeeds_without_warnings(task, cfg):
    env = sim.make(task, role_config=cfg, cameras=())
    for seed in EXPERT_SEEDS:
        result = sim.run_expert(task, role_config=cfg, seed=seed, env=env)
        assert result.success, (seed, result.failure_reason, result.detail)
        assert result.keyposes.shape == (result.steps, 2, 8)
        # the evaluation's keypose limit leaves a policy room for retries (the shoebox's 22 keyposes left 3, and
        # its closed-loop successes took 22-25)
        assert result.steps <= C.DEFAULT_MAX_STEPS - RETRY_ROOM, (seed, result.steps)
        assert env.sim.warnings() == {}, env.sim.warnings()
    again = sim.run_expert(task, role_config=cfg, seed=EXPERT_SEEDS[-1], env=env)
    np.testing.assert_array_equal(again.keyposes, result.keyposes)  # the same seed, the same episode


@pytest.mark.parametrize("task", TASKS)
def test_roles_flip_between_configurations(task):
    r0, r1 = sim.get_task(task).roles
    base = BimanualSim(task, C.BASE)
    rev = BimanualSim(task, C.REVERSED)
    assert base.roles == (r0, r1)
    assert rev.roles == (r1, r0)
    assert base.view.arm(0) == 0 and rev.view.arm(0) == 1


@pytest.mark.parametrize("task", TASKS)
def test_reversed_scene_is_the_mirror_image_of_the_base_scene(task):
    base, rev = BimanualSim(task, C.BASE), BimanualSim(task, C.REVERSED)
    for seed in range(5):
        # the same draw placed in both configurations: every object mirrors exactly about y = 0
        for s in (base, rev):
            s.reset(0)
            s.scene = s.task.sample(episode_rng(task, C.BASE, seed))
            s.task.place(s.view, s.scene)
            mujoco.mj_forward(s.model, s.cell.data)
        for body in base.task.state_bodies:
            bid = base.model.body(body).id
            np.testing.assert_allclose(rev.cell.data.xpos[bid], mirror_pos(base.cell.data.xpos[bid]), atol=1e-9)
            q_base = mat_to_quat(base.cell.data.xmat[bid].reshape(3, 3))
            q_rev = mat_to_quat(rev.cell.data.xmat[bid].reshape(3, 3))
            assert abs(q_rev @ mirror_quat(q_base)) == pytest.approx(1.0, abs=1e-9)
            # and the reversed view reads the base-frame pose back
            np.testing.assert_allclose(rev.view.body_pos(body), base.view.body_pos(body), atol=1e-9)


@pytest.mark.parametrize("task", TASKS)
def test_reversed_distribution_mirrors_base_distribution(task):
    # independent seeds: the object positions of the two configurations are mirror distributions
    base, rev = BimanualSim(task, C.BASE), BimanualSim(task, C.REVERSED)
    body = base.task.state_bodies[-1]
    bid = base.model.body(body).id
    ys = {C.BASE: [], C.REVERSED: []}
    for seed in range(40):
        for s, cfg in ((base, C.BASE), (rev, C.REVERSED)):
            s.reset(seed)
            ys[cfg].append(s.cell.data.xpos[bid][1])
    yb, yr = np.array(ys[C.BASE]), -np.array(ys[C.REVERSED])
    spread = max(yb.std(), 0.01)
    assert abs(yb.mean() - yr.mean()) < 0.6 * spread + 0.01
    assert not np.allclose(yb, yr)  # the streams are independent, not copies


@pytest.mark.slow
@pytest.mark.parametrize("cfg", C.ROLE_CONFIGS)
def test_the_shoebox_expert_puts_the_shoes_into_the_tray_whose_pose_varies_relative_to_the_box(cfg):
    from biroad.sim.tasks import shoes

    env = sim.make("take_shoes_out_of_box", role_config=cfg, cameras=())
    offsets = []
    for seed in EXPERT_SEEDS:
        assert sim.run_expert("take_shoes_out_of_box", role_config=cfg, seed=seed, env=env).success
        view = env.sim.view
        t_pos, t_rot = view.body_pos(shoes.TRAY), view.body_mat(shoes.TRAY)
        for name in shoes.SHOES:
            local = t_rot.T @ (view.body_pos(name) - t_pos)  # the view's base frame, in both configurations
            assert abs(local[0]) < shoes.TRAY_HALF[0] and abs(local[1]) < shoes.TRAY_HALF[1], (seed, name, local)
        b_rot = view.body_mat(shoes.BOX)
        turn = b_rot.T @ t_rot  # the tray's rotation in the box's frame
        offsets.append([*(b_rot.T @ (t_pos - view.body_pos(shoes.BOX))), np.arctan2(turn[1, 0], turn[0, 0])])
    offsets = np.array(offsets)
    # beside the box's wall on the taker's side, clear of it; not at one place in the box's frame
    assert (-offsets[:, 1] > shoes.WID / 2 + shoes.TRAY_HALF[1]).all()
    assert offsets[:, 0].std() > 0.005 and offsets[:, 1].std() > 0.003 and offsets[:, 3].std() > 0.02
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("cfg", C.ROLE_CONFIGS)
def test_the_opener_takes_the_lid_with_its_fingers_a_little_off_the_ridge_and_not_by_standing_on_it(cfg):
    """The fingers close across the ridge; the lid cannot move sideways, so a hand off the ridge's centre
    stops with one pad on it: within ``ARTICULATED_REACH`` the part is taken (``biroad.sim.grasp``)."""
    from biroad.sim.geometry import quat_to_mat
    from biroad.sim.grasp import ARTICULATED_REACH
    from biroad.sim.tasks import shoes

    env = sim.make("take_shoes_out_of_box", role_config=cfg, cameras=())
    seed = EXPERT_SEEDS[0]
    keyposes = sim.run_expert("take_shoes_out_of_box", role_config=cfg, seed=seed, env=env).keyposes
    opener = env.sim.view.arm(0)
    lid = env.sim.model.body(shoes.LID).id

    def held(offset) -> bool:  # the expert's approach, then its grasp keypose moved by offset (gripper frame)
        env.reset(seed=seed)
        env.step(keyposes[0])
        grasp = keyposes[1].copy()
        grasp[opener, :3] += quat_to_mat(grasp[opener, 3:7]) @ np.asarray(offset)
        env.step(grasp)
        assert env.sim.grasp.holding[1 - opener] is None
        return env.sim.grasp.holding[opener] == lid

    # y: the fingers' travel (across the ridge), x: along the ridge, z: down (the approach)
    for offset in ([0, 0, 0], [0, 0.01, 0], [0, -0.01, 0], [0.02, 0, 0], [-0.02, 0, 0], [0, 0, 0.008]):
        assert held(offset), offset
    # too far across (the free pad stops 5 cm short), too low (both pads stand on the lid), above the ridge
    assert ARTICULATED_REACH < 2 * 0.025
    for offset in ([0, 0.025, 0], [0, -0.025, 0], [0, 0, 0.02], [0, 0, -0.03]):
        assert not held(offset), offset
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("cfg", C.ROLE_CONFIGS)
def test_the_taker_closes_its_fingers_across_each_shoe_which_lies_across_the_box(cfg):
    """The shoes lie across the box, so the fingers close on a shoe's sides (5 cm apart), not on its top
    (expert version 7; the fingers used to close along the 14 cm shoe with both pads standing on it)."""
    from biroad.sim.geometry import quat_to_mat
    from biroad.sim.tasks import shoes

    env = sim.make("take_shoes_out_of_box", role_config=cfg, cameras=())
    seed = EXPERT_SEEDS[0]
    keyposes = sim.run_expert("take_shoes_out_of_box", role_config=cfg, seed=seed, env=env).keyposes
    view, taker = env.sim.view, env.sim.view.arm(1)
    shoe_ids = {env.sim.model.body(n).id for n in shoes.SHOES}

    def play(offset=(0.0, 0.0, 0.0)) -> list[float]:
        """The expert's episode, each shoe grasp keypose moved by ``offset`` (gripper frame): the finger
        opening at each shoe the taker takes."""
        env.reset(seed=seed)
        for name in shoes.SHOES:  # lying across the box: the shoe's length along the box's y
            assert abs(view.body_mat(name)[:, 0] @ view.body_mat(shoes.BOX)[:, 1]) > np.cos(np.radians(3))
        openings = []
        for action in keyposes:
            before = env.sim.grasp.holding[taker]
            if before is None and not action[taker, 7] and action[taker, 2] < C.TABLE_TOP_Z + 0.1:  # a grasp
                action = action.copy()
                action[taker, :3] += quat_to_mat(action[taker, 3:7]) @ np.asarray(offset)
            env.step(action)
            if before is None and env.sim.grasp.holding[taker] in shoe_ids:
                openings.append(env.sim.cell.gripper_opening(taker))
        return openings

    openings = play()
    assert len(openings) == 2 and np.allclose(openings, 2 * shoes.SHOE[1], atol=0.004), openings
    assert len(play((0.0, 0.01, 0.0))) == 2  # a hand 1 cm off along the fingers' travel still takes them
    assert play((0.0, 0.025, 0.0)) == []  # 2.5 cm off, one pad lands on the shoe's top: not taken
    env.close()


def test_only_a_part_on_a_joint_is_taken_with_one_pad_on_it(monkeypatch):
    """A free object one pad presses on (a shoe) is not taken: the first pad pushes a free object onto the
    second, so one that stops short is blocked, not grasped; a part on a joint (the lid) is."""
    from biroad.sim.tasks import shoes

    env = sim.make("take_shoes_out_of_box", cameras=())
    env.reset(seed=0)
    grasp, m = env.sim.grasp, env.sim.model
    lid, shoe = m.body(shoes.LID).id, m.body(shoes.SHOES[0]).id
    assert grasp.articulated[lid] and not grasp.articulated[shoe]
    monkeypatch.setattr(grasp, "_gap", lambda arm, free, body, closing: 0.0)  # the free pad right at it
    for body, taken in ((shoe, None), (lid, lid)):  # pad 0 presses on its side, pad 1 touches nothing
        monkeypatch.setattr(grasp, "_touched", lambda arm, pinch, b=body: (({b}, set()), ({b}, set())))
        assert grasp.closed_on(0) == taken
    env.close()
