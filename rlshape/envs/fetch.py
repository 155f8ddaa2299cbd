"""Gym-PickAndPlace (thesis Table 5.1, short horizon): ``FetchPickAndPlace-v4``.

The thesis's 25-d state with a *fixed goal on the table*:

* after every reset the goal is overwritten with :data:`GOAL` — the table point
  right under the gripper's initial position, ``(1.3419, 0.7491, 0.4247)``
  (``initial_gripper_xpos[:2]`` and the object's resting height). Fetch spawns
  the object at least 0.1 m (in xy) from that point, so no episode starts inside
  the goal set. The env's own ``compute_reward``/``is_success`` then use the fixed
  goal (``‖object − GOAL‖ < 0.05 m``, the env's ``distance_threshold``);
* the observation is only the dict's 25-d ``"observation"`` entry (gripper pos,
  object pos, relative pos, finger widths, object rotation, object linear and
  angular velocity, gripper linear velocity, finger velocities); the goal is a
  constant, so it is not appended (pass ``append_goal=True`` for a 28-d one, goal last);
* horizon 40 (``StepCounter``; the gym ``TimeLimit`` of 50 is never reached);
* reward ``is_success − 1`` in {−1, 0}; ``("next", "is_success")`` bool;
* the robot's joint positions and velocities in the observation are read through
  joint addresses resolved once (:class:`JointAddressCache`): the same values as
  gymnasium-robotics' own code, about a fifth less time per step.

The scripted expert (:func:`expert_action`) approaches above the object, descends,
closes the fingers, then carries the object to the goal; its sub-optimal variant
moves at half speed and carries the object through a high waypoint
(exaggerated lift).
"""
from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np
import torch

from rlshape.envs._rollout import collect_demos
from rlshape.envs.gym_utils import SelectObservation, noisy_expert_policy, vector_env, wrap_gym

gym.register_envs(gymnasium_robotics)

ENV_ID = "FetchPickAndPlace-v4"
HORIZON = 40
GOAL = (1.34193525, 0.74910105, 0.42469975)
OBS_DIM = 25


class FixedGoalWrapper(gym.Wrapper):
    """After each reset, overwrite the Fetch env's sampled goal with ``goal``."""

    def __init__(self, env: gym.Env, goal=GOAL) -> None:
        super().__init__(env)
        self.goal = np.asarray(goal, dtype=np.float64)

    def reset(self, **kwargs):
        _, info = self.env.reset(**kwargs)
        base = self.env.unwrapped
        base.goal = self.goal.copy()
        return base._get_obs(), info


class JointAddressCache:
    """gymnasium-robotics' ``mujoco_utils`` for one Fetch env, with ``robot_get_obs``
    reading the robot joints' qpos / qvel at addresses resolved once.

    Why: gymnasium-robotics (1.4) looks up each of Fetch's 15 robot joints by name
    with ``mj_name2id`` twice per observation (``get_joint_qpos`` and
    ``get_joint_qvel``): about 270 µs of a 1.3 ms PickAndPlace step on a 2-core CPU.
    The addresses are fixed by the model. Every robot joint of Fetch is a 1-dof hinge
    or slide, so ``data.qpos[addresses]`` is the same array; where that does not
    hold, or other joint names are passed, gymnasium-robotics' own function runs.
    Every other attribute is gymnasium-robotics' own.

    Install it with :meth:`install` (``make`` does, unless ``fast_obs=False``).

    Examples:
        >>> env = gym.make(ENV_ID)
        >>> JointAddressCache.install(env)
        >>> base = env.unwrapped
        >>> _ = env.reset(seed=0)
        >>> qpos, qvel = base._utils.robot_get_obs(base.model, base.data,
        ...                                        base._model_names.joint_names)
        >>> qpos.shape, qvel.shape, base._utils.cached
        ((15,), (15,), True)
    """

    def __init__(self, utils: Any, model: Any, joint_names: Sequence[str]) -> None:
        self.utils, self.joint_names = utils, joint_names
        robot = [n for n in joint_names if n.startswith("robot")]
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in robot]
        one_dof = (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
        self.cached = len(ids) > 1 and all(i >= 0 and model.jnt_type[i] in one_dof for i in ids)
        self.qpos = np.array([model.jnt_qposadr[i] for i in ids], dtype=np.intp)
        self.qvel = np.array([model.jnt_dofadr[i] for i in ids], dtype=np.intp)

    @classmethod
    def install(cls, env: gym.Env) -> None:
        """Put the cache on ``env``'s Fetch base env (no-op where there is none)."""
        base = env.unwrapped
        utils, names = getattr(base, "_utils", None), getattr(base, "_model_names", None)
        if utils is not None and names is not None and not isinstance(utils, cls):
            base._utils = cls(utils, base.model, names.joint_names)

    def robot_get_obs(self, model: Any, data: Any, joint_names: Sequence[str]):
        """``(qpos, qvel)`` of the robot joints, as ``mujoco_utils.robot_get_obs``."""
        if not self.cached or data.qpos is None or joint_names is not self.joint_names:
            return self.utils.robot_get_obs(model, data, joint_names)
        return data.qpos[self.qpos], data.qvel[self.qvel]

    def __getattr__(self, name: str) -> Any:  # only reached for names not set here
        if name == "utils" or name.startswith("__"):  # copy/pickle of a bare instance
            raise AttributeError(name)
        return getattr(self.utils, name)


def make(
    *,
    horizon: int = HORIZON,
    goal=GOAL,
    append_goal: bool = False,
    seed: int | None = None,
    device: torch.device | str = "cpu",
    num_envs: int = 1,
    fast_obs: bool = True,
):
    """FetchPickAndPlace with a fixed on-table goal as a sparse TorchRL env.

    ``num_envs > 1``: that many copies stepped together, batch size ``[num_envs]``
    (:func:`~rlshape.envs.gym_utils.vector_env`); ``set_seed(s)`` seeds copy ``i``
    with ``s + i``. ``fast_obs=False``: gymnasium-robotics' own observation code
    (same values, slower; see :class:`JointAddressCache`).
    """
    keys = ("observation", "desired_goal") if append_goal else "observation"

    def one() -> gym.Env:
        gym_env = FixedGoalWrapper(gym.make(ENV_ID, disable_env_checker=True), goal)
        if fast_obs:
            JointAddressCache.install(gym_env)
        return SelectObservation(gym_env, key=keys)

    return wrap_gym(vector_env(one, num_envs), horizon=horizon, success_info_key="is_success",
                    device=device, seed=seed, name="Fetch PickAndPlace")


def expert_action(obs: np.ndarray, quality: str = "optimal", goal=GOAL) -> np.ndarray:
    """Scripted pick-and-place action from the 25-d observation (stateless).

    Phases, decided from the observation alone: (1) move above the object with
    open fingers; (2) descend onto it; (3) close the fingers; (4) carry it to
    ``goal`` (the sub-optimal expert first lifts it 0.2 m above the goal).
    """
    grip, obj = obs[0:3], obj_pos(obs)
    fingers = obs[9] + obs[10]
    goal = np.asarray(goal)
    gain = 1.0 if quality == "optimal" else 0.5
    rel = obj - grip
    action = np.zeros(4)
    holding = np.linalg.norm(rel[:2]) < 0.02 and abs(rel[2]) < 0.02 and fingers < 0.06
    if holding:
        target = goal.copy()
        if quality == "suboptimal" and np.linalg.norm((goal - obj)[:2]) > 0.02:
            target[2] = goal[2] + 0.2
        elif np.linalg.norm((goal - obj)[:2]) > 0.04:
            target[2] = max(goal[2], obj[2]) + 0.03
        delta = target - obj
        action[3] = -1.0
    elif np.linalg.norm(rel[:2]) > 0.01:
        delta = obj + np.array([0.0, 0.0, 0.05 if quality == "optimal" else 0.12]) - grip
        action[3] = 1.0
    elif abs(rel[2]) > 0.01:
        delta = rel
        action[3] = 1.0
    else:  # around the object: close the fingers
        delta = rel
        action[3] = -1.0
    action[:3] = gain * delta / 0.05
    return np.clip(action, -1.0, 1.0)


def obj_pos(obs: np.ndarray) -> np.ndarray:
    return obs[3:6]


def expert_demos(
    num_episodes: int,
    *,
    quality: str = "optimal",
    noise: float = 0.0,
    obs_noise: float = 0.0,
    seed: int = 0,
    horizon: int = HORIZON,
    goal=GOAL,
    append_goal: bool = False,
    only_success: bool = True,
    return_success_rate: bool = False,
    progress=None,
    fast_obs: bool = True,
):
    """Demonstrations of the scripted pick-and-place expert (:func:`expert_action`).

    ``horizon``, ``goal``, ``append_goal`` and ``fast_obs`` are those of :func:`make`.

    ``noise``/``obs_noise``: std of Gaussian noise on the actions / on the
    expert's inputs (thesis §5.3). ``progress``: optional callable invoked at
    the start of every attempted episode.
    """
    env = make(horizon=horizon, goal=goal, append_goal=append_goal, seed=seed, fast_obs=fast_obs)
    rng = np.random.default_rng(seed)

    policy = noisy_expert_policy(
        lambda o, step: expert_action(o[:OBS_DIM], quality, goal),
        noise=noise, obs_noise=obs_noise, rng=rng, progress=progress,
    )

    demos, rate = collect_demos(
        env, policy, num_episodes, max_steps=horizon, only_success=only_success
    )
    env.close()
    return (demos, rate) if return_success_rate else demos


__all__ = ["make", "expert_demos", "expert_action", "JointAddressCache", "GOAL", "HORIZON",
           "OBS_DIM"]
