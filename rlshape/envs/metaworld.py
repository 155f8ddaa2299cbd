"""MetaWorld 3 tasks (thesis Table 5.1, long horizon): button press, drawer close, hammer.

``make(task="button-press-v3", obs="reduced"|"full", horizon=150, seed=None)``
builds ``gym.make("Meta-World/MT1", env_name=task, seed=seed)`` (the goal is
re-drawn from MetaWorld's 50 train tasks at every reset; ``env.set_seed(s)``
re-seeds that draw, see :class:`SeedOnReset`), wrapped by
:func:`rlshape.envs.gym_utils.wrap_gym`:

* reward ``= success - 1`` from ``info["success"]`` (MetaWorld's own dense reward
  is discarded), ``("next", "is_success")`` bool;
* horizon 150 by default (``StepCounter`` truncation; the thesis's table; the
  original code used 200 for hammer: pass ``horizon=200``). MetaWorld raises
  ``ValueError`` when stepped past its hard ``max_path_length`` of 500, so
  ``horizon > 500`` is refused here and the env is always reset before then;
* ``obs="full"``: the 39-d MetaWorld observation. ``obs="reduced"``: the thesis's
  9-d state ``(hand xyz, object xyz, goal xyz)`` = full indices
  :data:`REDUCED_INDICES` = ``[0, 1, 2, 4, 5, 6, 36, 37, 38]``. The 39-d layout is
  ``[0:3]`` hand position, ``[3]`` gripper opening, ``[4:7]`` first object
  position, ``[7:11]`` its quaternion, ``[11:18]`` second object pos+quat,
  ``[18:36]`` the same 18 values at the previous step, ``[36:39]`` goal position.

Experts are MetaWorld's scripted policies (``metaworld.policies.ENV_POLICY_MAP``).
"""
from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import torch

from rlshape.envs._rollout import collect_demos
from rlshape.envs.gym_utils import SelectObservation, noisy_expert_policy, wrap_gym

import metaworld  # noqa: F401  (registers the "Meta-World/*" gym ids)
import metaworld.policies as _mw_policies

# MetaWorld's scripted policies warn on every step whose P-gain saturates the
# [-1, 1] action box; that is expected for experts, so that one message is
# silenced around their calls.
_POLICY_WARNING = r"Constant\(s\) may be too high"

HORIZON = 150
MAX_PATH_LENGTH = 500
FULL_DIM = 39
REDUCED_INDICES = (0, 1, 2, 4, 5, 6, 36, 37, 38)
TASKS = ("button-press-v3", "drawer-close-v3", "hammer-v3")
# Sub-optimal experts: the scripted policy's xyz moves are scaled down (slower)
# and, for the first DETOUR_STEPS steps, replaced by a move straight up (detour).
# Hammer needs 0.7: at half speed the swing no longer drives the nail in.
SUBOPTIMAL_SPEED = {"button-press-v3": 0.5, "drawer-close-v3": 0.5, "hammer-v3": 0.7}
DETOUR_STEPS = 10


class SeedOnReset(gym.Wrapper):
    """Make ``reset(seed=s)`` seed MetaWorld (what TorchRL's ``set_seed`` calls).

    MetaWorld's ``SawyerXYZEnv.reset`` ignores its ``seed`` argument ("use
    ``seed()`` instead"), and the task (goal) is drawn by the wrapper stack from
    the unwrapped env's ``np_random`` *before* that reset, so without this
    ``env.set_seed`` would not make episodes reproducible.
    """

    def reset(self, *, seed: int | None = None, options=None):
        if seed is not None:
            self.env.unwrapped.seed(int(seed))
        return self.env.reset(options=options)


def make(
    task: str = "button-press-v3",
    *,
    obs: str = "reduced",
    horizon: int = HORIZON,
    seed: int | None = None,
    device: torch.device | str = "cpu",
):
    """The MetaWorld task ``task`` as a sparse TorchRL env (see module docstring)."""
    if obs not in ("reduced", "full"):
        raise ValueError(f"obs must be 'reduced' or 'full', got {obs!r}")
    if not 1 <= horizon <= MAX_PATH_LENGTH:
        raise ValueError(
            f"horizon must be in [1, {MAX_PATH_LENGTH}] (MetaWorld's max_path_length), "
            f"got {horizon}"
        )
    # the MT1 benchmark's 50 train goals are generated from this seed (0 if None,
    # so that set_seed alone makes the env reproducible)
    gym_env = gym.make(
        "Meta-World/MT1", env_name=task, seed=0 if seed is None else seed,
        disable_env_checker=True,
    )
    gym_env = SelectObservation(
        SeedOnReset(gym_env), indices=REDUCED_INDICES if obs == "reduced" else None
    )
    return wrap_gym(gym_env, horizon=horizon, success_info_key="success",
                    device=device, seed=seed, name=f"MetaWorld {task}")


def scripted_policy(task: str):
    """MetaWorld's scripted expert for ``task`` (``get_action(obs39) -> action4``)."""
    return _mw_policies.ENV_POLICY_MAP[task]()


def reduce_observation(observation: torch.Tensor) -> torch.Tensor:
    """39-d full observation -> 9-d reduced one (hand, object, goal)."""
    return observation[..., list(REDUCED_INDICES)]


def expert_demos(
    num_episodes: int,
    *,
    task: str = "button-press-v3",
    quality: str = "optimal",
    noise: float = 0.0,
    obs_noise: float = 0.0,
    seed: int = 0,
    obs: str = "reduced",
    horizon: int = HORIZON,
    only_success: bool = True,
    return_success_rate: bool = False,
    progress=None,
):
    """Demonstrations of MetaWorld's scripted expert.

    ``quality="suboptimal"``: the expert first moves straight up for
    ``DETOUR_STEPS`` steps, then follows the scripted policy at
    ``SUBOPTIMAL_SPEED[task]`` × its xyz speed (longer episodes, lower return).
    ``noise``/``obs_noise``: std of Gaussian noise on the actions / on the
    expert's inputs (thesis §5.3). The rollouts use the 39-d observation the
    scripted policy needs; with ``obs="reduced"`` the stored observations are
    then sliced to the 9-d state (exactly what the reduced env reports).
    ``progress``: optional zero-argument callable invoked at the start of every
    attempted episode (the CLI's progress bar).
    """
    env = make(task, obs="full", horizon=horizon, seed=seed)
    expert = scripted_policy(task)
    rng = np.random.default_rng(seed)

    def act(o: np.ndarray, step: int) -> torch.Tensor:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=_POLICY_WARNING)
            action = torch.as_tensor(expert.get_action(o), dtype=torch.float32)
        if quality == "suboptimal":
            if step < DETOUR_STEPS:
                action[:3] = torch.tensor([0.0, 0.0, 1.0])
            else:
                action[:3] = action[:3] * SUBOPTIMAL_SPEED.get(task, 0.5)
        return action

    policy = noisy_expert_policy(act, noise=noise, obs_noise=obs_noise, rng=rng, progress=progress)

    demos, rate = collect_demos(
        env, policy, num_episodes, max_steps=horizon, only_success=only_success
    )
    if obs == "reduced":
        demos.set("observation", reduce_observation(demos["observation"]))
        demos.set(("next", "observation"), reduce_observation(demos["next", "observation"]))
    env.close()
    return (demos, rate) if return_success_rate else demos


__all__ = ["make", "expert_demos", "scripted_policy", "SeedOnReset", "reduce_observation",
           "REDUCED_INDICES", "HORIZON", "TASKS"]
