"""Shared helpers that turn gymnasium robotics envs into the project's sparse tasks.

Every robotics task is built the same way::

    gym env  ->  (gym-level observation selection, float32)  ->  GymWrapper
             ->  SuccessInfoReader  (info["success"/"is_success"] -> "is_success")
             ->  ActionCheck  (a NaN/inf action or one of the wrong size: ValueError)
             ->  StepCounter(horizon)  (truncation, TorchRL transform)
             ->  SparseSuccessReward   (reward = is_success - 1, TorchRL transform)

so ``("next", "reward")`` is in {-1, 0} (float32, ``[*B, 1]``) and
``("next", "is_success")`` is a bool ``[*B, 1]`` observation entry.

Several envs per TorchRL step (``num_envs > 1`` in the task factories): the gym
env is a gymnasium ``SyncVectorEnv`` of ``num_envs`` copies (:func:`vector_env`)
with auto-reset *disabled*, so TorchRL's ``StepCounter`` ends the episodes and the
collector resets them (``GymWrapper`` passes its ``reset_mask``), exactly as for
one env: the last step of an episode keeps its own observation and info, with no
``final_obs``/``final_info`` swap. The env's batch size is ``[num_envs]``.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite
from torchrl.envs import Compose, StepCounter, TransformedEnv
from torchrl.envs.gym_like import BaseInfoDictReader
from torchrl.envs.libs.gym import GymWrapper
from torchrl.envs.transforms import Transform

SUCCESS_KEY = "is_success"


class SuccessInfoReader(BaseInfoDictReader):
    """Read ``info[info_key]`` into a bool ``"is_success"`` entry of shape ``[1]``.

    Why not :class:`torchrl.envs.default_info_dict_reader`: it calls ``val.dtype``
    on every value, and MetaWorld's infos are plain Python floats (``0.0``/``1.0``),
    so the stock reader raises ``AttributeError``. This reader accepts Python
    floats/bools, numpy scalars and 0-d/1-element arrays, and writes ``False``
    when the key is missing (e.g. the empty info dict returned by ``reset``).

    A vector env's info holds one value per env (an array of ``num_envs``); pass
    ``batch_size=(num_envs,)`` and the entry is ``[num_envs, 1]``.
    """

    def __init__(self, info_key: str = "success", out_key: str = SUCCESS_KEY,
                 batch_size: Sequence[int] = ()) -> None:
        self.info_key = info_key
        self.out_key = out_key
        self.batch_size = torch.Size(batch_size)
        self._info_spec = Composite(
            {out_key: Bounded(False, True, (*self.batch_size, 1), dtype=torch.bool)},
            shape=self.batch_size,
        )

    def __call__(self, info_dict: dict[str, Any], tensordict: TensorDictBase) -> TensorDictBase:
        val = info_dict.get(self.info_key, 0.0) if isinstance(info_dict, dict) else 0.0
        val = np.asarray(val, dtype=np.float64).reshape(-1)
        n = self.batch_size.numel()
        if n > 1 and val.size == 1:  # a key missing from a vector env's info
            val = np.repeat(val, n)
        success = torch.as_tensor(val[:n] > 0.5).reshape(*self.batch_size, 1)
        tensordict.set(self.out_key, success)
        return tensordict

    @property
    def info_spec(self) -> Composite:
        return self._info_spec


class SparseSuccessReward(Transform):
    """Replace the env's reward with ``is_success - 1`` (thesis §5.2: r = -1 outside G).

    Reads ``success_key`` from the *next* tensordict and writes a float32
    ``"reward"`` of shape ``[*B, 1]`` in {-1, 0}.
    """

    def __init__(self, success_key: str = SUCCESS_KEY, reward_key: str = "reward") -> None:
        super().__init__(in_keys=[success_key], out_keys=[reward_key])
        self.success_key, self.reward_key = success_key, reward_key

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        success = next_tensordict.get(self.success_key)
        next_tensordict.set(self.reward_key, success.to(torch.float32) - 1.0)
        return next_tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:  # pragma: no cover
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        parent = self.parent
        shape = (*parent.batch_size, 1) if parent is not None else (1,)
        device = parent.device if parent is not None else None
        reward_spec[self.reward_key] = Bounded(
            -1.0, 0.0, shape, dtype=torch.float32, device=device
        )
        return reward_spec


class ActionCheck(Transform):
    """Refuse an action of the wrong size, or with NaN/inf entries, before it reaches
    the simulator.

    Why: gymnasium-robotics reports a wrong size as ``"Action dimension mismatch"``
    and MetaWorld as a bare ``AssertionError``, and both pass a NaN action on to
    MuJoCo, which only writes "the simulation is unstable" to ``MUJOCO_LOG.TXT``
    and resets its state in the middle of the episode, so the run learns from a
    transition that never happened. Actions outside the box are not refused: the
    tasks clip them to ``[-1, 1]``, as they define.

    Args:
        task: the task's name, for the messages.
        action_dim: the size of one action.
    """

    def __init__(self, task: str, action_dim: int, action_key: str = "action") -> None:
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[action_key],
                         out_keys_inv=[action_key])
        self.task, self.action_dim = task, int(action_dim)

    def _inv_apply_transform(self, action: torch.Tensor) -> torch.Tensor:
        if action.shape[-1:] != (self.action_dim,):
            raise ValueError(f"{self.task} expects actions of size {self.action_dim}, got "
                             f"shape {tuple(action.shape)}")
        if action.numel() and not math.isfinite(float(action.abs().amax())):  # NaN propagates
            bad = int((~torch.isfinite(action)).sum())
            raise ValueError(f"{self.task} received a non-finite (NaN/inf) action: {bad} of "
                             f"its {action.numel()} entries (shape {tuple(action.shape)})")
        return action


class SelectObservation(gym.ObservationWrapper):
    """Gym-level observation selection: ``obs[key]`` (dict obs; a sequence of keys
    is concatenated in that order) then ``[..., indices]``.

    The result is float32 with an unbounded ``Box`` space (MetaWorld's own obs
    bounds are violated by its observations, which would trip spec checks).
    """

    def __init__(self, env: gym.Env, *, key: str | Sequence[str] | None = None,
                 indices: Sequence[int] | None = None) -> None:
        super().__init__(env)
        self.keys = None if key is None else ([key] if isinstance(key, str) else list(key))
        self.indices = None if indices is None else np.asarray(indices, dtype=np.int64)
        if self.keys is None:
            full_dim = env.observation_space.shape[-1]
        else:
            full_dim = sum(env.observation_space[k].shape[-1] for k in self.keys)
        dim = full_dim if self.indices is None else len(self.indices)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (dim,), dtype=np.float32)

    def observation(self, observation):
        if self.keys is not None:
            observation = np.concatenate([np.asarray(observation[k]) for k in self.keys], -1)
        observation = np.asarray(observation)
        if self.indices is not None:
            observation = observation[..., self.indices]
        return observation.astype(np.float32)


def vector_env(make_one: Callable[[], gym.Env], num_envs: int) -> gym.Env:
    """``make_one()`` itself for ``num_envs == 1``, else a gymnasium ``SyncVectorEnv``
    of ``num_envs`` copies with auto-reset disabled (TorchRL resets the envs)."""
    if not (isinstance(num_envs, int) and num_envs >= 1):
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    if num_envs == 1:
        return make_one()
    return gym.vector.SyncVectorEnv([make_one] * num_envs,
                                    autoreset_mode=gym.vector.AutoresetMode.DISABLED)


def wrap_gym(
    gym_env: gym.Env,
    *,
    horizon: int,
    success_info_key: str,
    device: torch.device | str = "cpu",
    seed: int | None = None,
    name: str | None = None,
) -> TransformedEnv:
    """Wrap a (float32-observation) gym env, or a :func:`vector_env` of them, into
    the project's sparse TorchRL task (batch size ``[]``, or ``[num_envs]``);
    ``name`` (default: the gym env's id) appears in :class:`ActionCheck`'s errors."""
    if name is None:
        spec = getattr(gym_env, "spec", None) or getattr(
            next(iter(getattr(gym_env, "envs", [])), None), "spec", None)
        name = getattr(spec, "id", None) or type(gym_env.unwrapped).__name__
    env = GymWrapper(gym_env, device=device)
    env.set_info_dict_reader(SuccessInfoReader(success_info_key, batch_size=env.batch_size))
    env = TransformedEnv(env, Compose(ActionCheck(name, env.action_spec.shape[-1]),
                                      StepCounter(max_steps=horizon), SparseSuccessReward()))
    if seed is not None:
        env.set_seed(seed)
    return env


def add_action_noise(action: torch.Tensor, noise: float, generator: np.random.Generator | None,
                     low: float = -1.0, high: float = 1.0) -> torch.Tensor:
    """Gaussian actuation noise (thesis §5.3), clipped back into the action box."""
    if noise > 0:
        rng = generator if generator is not None else np.random.default_rng()
        action = action + torch.as_tensor(
            rng.normal(0.0, noise, size=tuple(action.shape)), dtype=action.dtype
        )
    return action.clamp(low, high)


def noisy_expert_policy(
    expert: Callable[[np.ndarray, int], Any],
    *,
    noise: float,
    obs_noise: float,
    rng: np.random.Generator,
    progress: Callable[[], None] | None = None,
    after_noise: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> Callable[[TensorDictBase], TensorDictBase]:
    """A TensorDict policy around a scripted ``expert(obs, step) -> action``.

    Gaussian noise of std ``obs_noise`` perturbs the expert's inputs (measurement
    noise) and of std ``noise`` its actions (actuation noise, thesis §5.3);
    ``after_noise`` post-processes the noisy action (e.g. zero a locked axis);
    ``progress`` is called at the start of every episode (the CLI's bar).
    """

    def policy(td: TensorDictBase) -> TensorDictBase:
        step = int(td.get("step_count", torch.zeros(1)).reshape(-1)[0])
        if step == 0 and progress is not None:
            progress()
        o = td["observation"].numpy().astype(np.float64)
        if obs_noise > 0:
            o = o + rng.normal(0.0, obs_noise, size=o.shape)
        action = torch.as_tensor(expert(o, step), dtype=torch.float32)
        action = add_action_noise(action, noise, rng)
        if after_noise is not None:
            action = after_noise(action)
        return td.set("action", action)

    return policy


__all__ = [
    "noisy_expert_policy",
    "SUCCESS_KEY",
    "SuccessInfoReader",
    "SparseSuccessReward",
    "ActionCheck",
    "SelectObservation",
    "wrap_gym",
    "vector_env",
    "add_action_noise",
]
