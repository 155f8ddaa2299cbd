"""Robotics tasks (Fetch pick-and-place, pegs, MetaWorld) and their scripted experts."""
from __future__ import annotations

import copy
import functools

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco")

from torchrl.envs import ParallelEnv, SerialEnv  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from rlshape.envs import expert_demos, make_env  # noqa: E402

# (task, obs dim, horizon, simulator module)
TASKS = [
    ("peg2d", 6, 40, "mujoco"),
    ("peg3d", 6, 40, "mujoco"),
    ("fetch-pick-place", 25, 40, "gymnasium_robotics"),
    ("mw-button-press", 9, 150, "metaworld"),
    ("mw-drawer-close", 9, 150, "metaworld"),
    ("mw-hammer", 9, 150, "metaworld"),
]
IDS = [t[0] for t in TASKS]


def _need(module: str) -> None:
    pytest.importorskip(module)


def _check_sparse(td) -> None:
    reward = td["next", "reward"]
    success = td["next", "is_success"]
    assert reward.dtype == torch.float32 and reward.shape[-1] == 1
    assert success.dtype == torch.bool and success.shape == reward.shape
    assert set(reward.unique().tolist()) <= {-1.0, 0.0}
    assert torch.equal(reward, success.float() - 1.0)


@pytest.mark.parametrize("name,obs_dim,horizon,module", TASKS, ids=IDS)
def test_env_specs_step_reset_and_sparse_reward(name, obs_dim, horizon, module):
    _need(module)
    env = make_env(name, seed=0)
    check_env_specs(env, seed=0)
    td = env.reset()
    assert td["observation"].shape == (obs_dim,) and td["observation"].dtype == torch.float32
    assert env.action_spec.shape == (4,)
    # a random rollout a few steps past the horizon: truncation at the horizon, then reset
    rollout = env.rollout(horizon + 3, break_when_any_done=False)
    _check_sparse(rollout)
    done = rollout["next", "done"].reshape(-1)
    assert done[horizon - 1] and not done[: horizon - 1].any()
    assert rollout["next", "truncated"].reshape(-1)[horizon - 1]
    assert int(rollout["step_count"].reshape(-1)[horizon]) == 0  # auto-reset after the horizon
    env.close()


@pytest.mark.parametrize("name,obs_dim,horizon,module", TASKS, ids=IDS)
def test_env_seeding_is_reproducible(name, obs_dim, horizon, module):
    _need(module)
    actions = torch.linspace(-1, 1, 4 * 8).reshape(8, 4)

    def run(seed):
        env = make_env(name)
        env.set_seed(seed)
        td = env.reset()
        obs = [td["observation"]]
        for a in actions:
            td = env.step(td.set("action", a))
            obs.append(td["next", "observation"])
            td = td["next"]
        env.close()
        return torch.stack(obs)

    torch.testing.assert_close(run(3), run(3), rtol=0, atol=0)


@pytest.mark.parametrize("name,obs_dim,horizon,module", TASKS, ids=IDS)
def test_serial_env(name, obs_dim, horizon, module):
    _need(module)
    env = SerialEnv(2, functools.partial(make_env, name))
    env.set_seed(0)
    rollout = env.rollout(5)
    assert rollout.batch_size == (2, 5)
    assert rollout["next", "observation"].shape == (2, 5, obs_dim)
    _check_sparse(rollout)
    env.close()


# measured in test_expert_success_and_quality; the tests assert >= 90 % optimal success
@pytest.mark.parametrize("name,obs_dim,horizon,module", TASKS, ids=IDS)
def test_expert_success_and_quality(name, obs_dim, horizon, module):
    _need(module)
    n = 10 if horizon <= 40 else 4
    opt, opt_rate = expert_demos(name, n, quality="optimal", seed=1,
                                 only_success=False, return_success_rate=True)
    sub, sub_rate = expert_demos(name, n, quality="suboptimal", seed=1,
                                 only_success=False, return_success_rate=True)
    assert opt_rate >= 0.9, f"{name}: optimal expert succeeded on {opt_rate:.0%}"
    assert sub_rate >= 0.75, f"{name}: sub-optimal expert succeeded on {sub_rate:.0%}"
    opt_return = opt["next", "reward"].sum().item() / n
    sub_return = sub["next", "reward"].sum().item() / n
    assert sub_return < opt_return - 2, (name, opt_return, sub_return)
    # the demo format (rlshape.data.datasets)
    for demos in (opt, sub):
        assert demos.batch_dims == 1
        assert demos["observation"].shape[-1] == obs_dim
        assert demos["action"].shape[-1] == 4 and demos["action"].dtype == torch.float32
        assert demos["next", "observation"].shape == demos["observation"].shape
        assert demos["episode"].dtype == torch.int64 and demos["step"].dtype == torch.int64
        assert demos["action"].abs().max() <= 1.0
        _check_sparse(demos)


@pytest.mark.parametrize("name", ["peg3d", "fetch-pick-place"])
def test_only_success_and_noise(name):
    _need("gymnasium_robotics" if name.startswith("fetch") else "mujoco")
    clean = expert_demos(name, 3, seed=0)
    noisy = expert_demos(name, 3, seed=0, noise=0.1)
    # only successful episodes are kept: every episode ends inside the goal set
    for demos in (clean, noisy):
        last = torch.cat([demos["episode"][1:] != demos["episode"][:-1], torch.tensor([True])])
        assert demos["next", "is_success"].reshape(-1)[last].all()
        assert int(demos["episode"].max()) == 2
    n = min(clean.shape[0], noisy.shape[0])
    assert not torch.equal(clean["action"][:n], noisy["action"][:n])


def test_peg2d_is_planar():
    from rlshape.envs import peg

    env = make_env("peg2d", seed=0)
    y0 = env.reset()["observation"][1]
    torch.manual_seed(0)  # the random actions: not whatever the tests before left in torch's RNG
    rollout = env.rollout(10, break_when_any_done=False)  # random actions, y included
    # the y action is zeroed and the mocap target kept at the start y; the Fetch arm
    # (7 joints behind a soft mocap weld) still sways about 1 mm in y while it moves in
    # x-z (at most 1.5 mm over 60 seeds of random actions; 2.6 mm once, unseeded), far
    # inside the hole's 1 cm clearance
    torch.testing.assert_close(rollout["next", "observation"][:, 1], y0.expand(10), atol=2e-3, rtol=0)
    demos = expert_demos("peg2d", 2)
    assert (demos["action"][:, 1] == 0).all()
    assert peg.GOAL[1] == pytest.approx(float(y0), abs=1e-4)  # start noise settles within µm


def test_peg_action_scale_and_gripper_channel_ignored():
    from rlshape.envs import peg

    gym_env = peg.PegInsertionGymEnv()
    obs0, _ = gym_env.reset(seed=0)
    obs1, *_ = gym_env.step(np.array([0.0, 0.0, 1.0, 1.0]))
    gym_env.reset(seed=0)
    obs1b, *_ = gym_env.step(np.array([0.0, 0.0, 1.0, -1.0]))
    np.testing.assert_allclose(obs1, obs1b)  # the 4th (gripper) channel does nothing
    assert 0.02 < obs1[2] - obs0[2] <= 0.05 + 1e-6  # at most 0.05 m per step
    for _ in range(3):
        obs, *_ = gym_env.step(np.array([0.0, 0.0, 1.0, 0.0]))
    assert 0.1 < obs[2] - obs0[2] <= 0.2 + 1e-6
    for _ in range(20):  # the mocap target is clipped to the workspace
        obs, *_ = gym_env.step(np.array([0.0, 0.0, 1.0, 0.0]))
    assert obs[2] <= peg.WORKSPACE_HIGH[2] + 1e-3


def test_peg_scene_is_the_fetch_robot_with_a_peg_and_a_hole():
    import mujoco

    from rlshape.envs import peg

    gym_env = peg.PegInsertionGymEnv(planar=True)  # starts level with the hole in y
    base = gym_env.unwrapped
    model = gym_env.model
    assert isinstance(base, peg.MujocoFetchEnv) and base.n_substeps == 20
    assert model.opt.timestep == pytest.approx(0.002)
    # the gymnasium-robotics Fetch robot: its arm joints, mocap body and mocap weld
    for joint in ("robot0:shoulder_pan_joint", "robot0:elbow_flex_joint", "robot0:wrist_roll_joint"):
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint) >= 0
    assert model.nmocap == 1 and model.body("robot0:mocap").mocapid[0] == 0
    hand = model.body("robot0:gripper_link").id
    assert model.body("peg").parentid[0] == hand  # the peg is rigidly part of the gripper
    gym_env.reset(seed=0)
    # the hole's walls stop the peg: pushing straight at them from the start height
    # leaves the peg's face at the wall's outer face (x = 1.24, < 3 mm penetration)
    for _ in range(8):
        gym_env.step(np.array([1.0, 0.0, 0.0, 0.0]))
    tip = gym_env.data.site_xpos[model.site("peg_tip").id]
    assert tip[2] < peg.WALL_TOP and tip[0] + 0.015 < peg.GOAL[0] - 0.06 + 3e-3
    assert not gym_env.is_success()
    gym_env.close()


def test_fetch_goal_is_fixed_on_table():
    pytest.importorskip("gymnasium_robotics")
    from rlshape.envs import fetch

    env = make_env("fetch-pick-place", seed=0)
    base = env.base_env._env.unwrapped
    starts = []
    for seed in range(3):
        env.set_seed(seed)
        td = env.reset()
        np.testing.assert_allclose(base.goal, fetch.GOAL)
        starts.append(td["observation"][3:6])
        # the object never starts inside the goal set
        assert not td["is_success"].item()
    assert not torch.allclose(starts[0], starts[1])  # the object start is random
    assert fetch.GOAL[2] == pytest.approx(base.height_offset)
    env28 = fetch.make(append_goal=True, seed=0)
    obs = env28.reset()["observation"]
    assert obs.shape == (28,)
    np.testing.assert_allclose(obs[-3:].numpy(), fetch.GOAL, rtol=1e-6)


def test_fetch_joint_address_cache_gives_gymnasium_robotics_observations():
    """The cached joint addresses give the package's own observation arrays, bit for
    bit, over random steps and resets; other joint names go to its own function."""
    pytest.importorskip("gymnasium_robotics")
    from gymnasium_robotics.utils import mujoco_utils

    from rlshape.envs import fetch

    fast, stock = fetch.make(seed=3, num_envs=2), fetch.make(seed=3, num_envs=2, fast_obs=False)
    base = fast.base_env._env.envs[0].unwrapped
    assert isinstance(base._utils, fetch.JointAddressCache) and base._utils.cached
    assert stock.base_env._env.envs[0].unwrapped._utils is mujoco_utils
    names = base._model_names.joint_names
    qpos, qvel = base._utils.robot_get_obs(base.model, base.data, names)
    ref_qpos, ref_qvel = mujoco_utils.robot_get_obs(base.model, base.data, names)
    assert qpos.dtype == ref_qpos.dtype and qpos.shape == ref_qpos.shape == (15,)
    np.testing.assert_array_equal(qpos, ref_qpos)
    np.testing.assert_array_equal(qvel, ref_qvel)
    subset = list(names[:8])  # not the env's own list: the package's function runs
    for mine, ref in zip(base._utils.robot_get_obs(base.model, base.data, subset),
                         mujoco_utils.robot_get_obs(base.model, base.data, subset)):
        np.testing.assert_array_equal(mine, ref)
    assert base._utils.get_site_xpos is mujoco_utils.get_site_xpos  # the rest: theirs
    assert copy.copy(base._utils).cached  # no recursion through __getattr__

    class _NoRobotObs:  # the package's robot_get_obs must not run on the env's own names
        def __getattr__(self, name):
            if name == "robot_get_obs":
                raise AssertionError("gymnasium-robotics' robot_get_obs ran")
            return getattr(mujoco_utils, name)

    base._utils.utils = _NoRobotObs()
    base._get_obs()
    base._utils.utils = mujoco_utils
    g = torch.Generator().manual_seed(0)
    td_fast, td_stock = fast.reset(), stock.reset()
    for _ in range(120):  # three resets at the horizon of 40
        action = torch.rand(2, 4, generator=g) * 2 - 1
        td_fast = fast.step(td_fast.set("action", action))
        td_stock = stock.step(td_stock.set("action", action.clone()))
        assert torch.equal(td_fast["next", "observation"], td_stock["next", "observation"])
        td_fast, td_stock = td_fast["next"], td_stock["next"]
        if td_fast["done"].any():
            td_fast, td_stock = fast.reset(), stock.reset()
            assert torch.equal(td_fast["observation"], td_stock["observation"])
    # the demos too (the recipes pass env.kwargs to expert_demos as well)
    demos = [fetch.expert_demos(1, seed=1, fast_obs=f) for f in (True, False)]
    assert torch.equal(demos[0]["observation"], demos[1]["observation"])


def test_metaworld_obs_options_and_limits():
    pytest.importorskip("metaworld")
    from rlshape.envs import metaworld as mw

    full = make_env("mw-button-press", obs="full", seed=0)
    reduced = make_env("mw-button-press", obs="reduced", seed=0)
    o_full, o_red = full.reset()["observation"], reduced.reset()["observation"]
    assert o_full.shape == (39,) and o_red.shape == (9,)
    torch.testing.assert_close(o_full[list(mw.REDUCED_INDICES)], o_red)
    # goal entries are real (not zeroed by partial observability)
    assert o_red[6:].abs().sum() > 0
    with pytest.raises(ValueError, match="horizon"):
        make_env("mw-hammer", horizon=600)
    with pytest.raises(ValueError, match="obs"):
        make_env("mw-hammer", obs="pixels")
    # the env is always reset before MetaWorld's hard 500-step limit
    env = make_env("mw-drawer-close", horizon=10, seed=0)
    rollout = env.rollout(520, break_when_any_done=False)
    assert rollout["next", "truncated"].sum() == 52
    # demos with obs="reduced" are the full demos sliced to the 9-d state
    d_full = expert_demos("mw-button-press", 1, obs="full", seed=2)
    d_red = expert_demos("mw-button-press", 1, obs="reduced", seed=2)
    torch.testing.assert_close(mw.reduce_observation(d_full["observation"]), d_red["observation"])
    torch.testing.assert_close(d_full["action"], d_red["action"])


def test_success_info_reader_accepts_python_floats():
    from tensordict import TensorDict

    from rlshape.envs.gym_utils import SuccessInfoReader

    reader = SuccessInfoReader("success")
    for value, expected in [(1.0, True), (0.0, False), (np.float32(1.0), True),
                            (True, True), (np.array([0.0]), False)]:
        td = reader({"success": value, "near_object": 0.3}, TensorDict({}, []))
        assert td["is_success"].dtype == torch.bool and td["is_success"].item() is expected
    assert reader({}, TensorDict({}, []))["is_success"].item() is False
    assert "is_success" in reader.info_spec.keys()


def test_success_info_reader_reads_one_flag_per_vector_env_copy():
    from tensordict import TensorDict

    from rlshape.envs.gym_utils import SuccessInfoReader

    reader = SuccessInfoReader("is_success", batch_size=(3,))
    td = reader({"is_success": np.array([1.0, 0.0, 1.0]), "_is_success": np.ones(3, bool)},
                TensorDict({}, [3]))
    assert td["is_success"].tolist() == [[True], [False], [True]]
    assert reader({}, TensorDict({}, [3]))["is_success"].shape == (3, 1)  # a reset's info
    assert reader.info_spec["is_success"].shape == (3, 1)


@pytest.mark.parametrize("name", ["fetch-pick-place", "peg3d"])
def test_num_envs_copy_i_is_the_single_env_seeded_seed_plus_i(name):
    """``num_envs=3`` seeded 5 steps three envs that, under the same (expert) actions,
    give exactly the single env seeded 5, 6, 7: observations, success and reward,
    over two episodes (TorchRL's StepCounter ends them and resets the copies)."""
    _need("mujoco")
    from rlshape.envs.fetch import expert_action as fetch_expert

    def policy(td):  # one action per state, whatever the batch shape
        obs = td["observation"].numpy().astype(np.float64)
        rows = obs.reshape(-1, obs.shape[-1])
        if name == "fetch-pick-place":
            act = np.stack([fetch_expert(o) for o in rows])
        else:
            act = np.tile([0.3, -0.2, 0.1, 0.0], (len(rows), 1))
        act = torch.as_tensor(act, dtype=torch.float32).reshape(*obs.shape[:-1], 4)
        return td.set("action", act)

    env = make_env(name, num_envs=3)
    assert env.batch_size == (3,)
    env.set_seed(5)
    batched = env.rollout(80, policy, break_when_any_done=False)
    assert batched.shape == (3, 80)
    assert batched["step_count"][:, 40].eq(0).all()  # the copies were reset after 40 steps
    for i in range(3):
        single = make_env(name)
        single.set_seed(5 + i)
        first = single.rollout(40, policy, break_when_any_done=False)
        second = single.rollout(40, policy, break_when_any_done=False)
        for t, one in ((slice(0, 40), first), (slice(40, 80), second)):
            for key in [("next", "observation"), ("next", "is_success"), ("next", "reward")]:
                torch.testing.assert_close(batched[key][i, t], one[key], rtol=0, atol=0)
    if name == "fetch-pick-place":
        assert batched["next", "is_success"].any()  # the expert succeeds: success is read


def test_num_envs_is_refused_by_a_task_without_it():
    from omegaconf import OmegaConf

    from rlshape.tasks import make_task

    _need("metaworld")
    cfg = OmegaConf.create({"seed": 0, "env": {"name": "mw-hammer", "kwargs": {}, "num_envs": 2}})
    with pytest.raises(ValueError, match=r"env.num_envs=2 refused by mw-hammer"):
        make_task(cfg, torch.device("cpu"))


@pytest.mark.slow
@pytest.mark.parametrize("name,obs_dim,horizon,module", TASKS, ids=IDS)
def test_parallel_env(name, obs_dim, horizon, module):
    _need(module)
    env = ParallelEnv(2, functools.partial(make_env, name), mp_start_method="spawn")
    try:
        check_env_specs(env, seed=0)
        rollout = env.rollout(horizon + 2, break_when_any_done=False)
        assert rollout.batch_size == (2, horizon + 2)
        _check_sparse(rollout)
        assert rollout["next", "truncated"][:, horizon - 1].all()
    finally:
        env.close()


@pytest.mark.slow
@pytest.mark.parametrize("name,obs_dim,horizon,module", TASKS, ids=IDS)
def test_expert_success_rate_many_episodes(name, obs_dim, horizon, module):
    _need(module)
    n = 50 if horizon <= 40 else 20
    _, rate = expert_demos(name, n, seed=7, only_success=False, return_success_rate=True)
    assert rate >= 0.9
    _, rate = expert_demos(name, n, seed=7, noise=0.1, only_success=False, return_success_rate=True)
    assert rate >= 0.8
