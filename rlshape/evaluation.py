"""Deterministic policy evaluation on the sparse-reward tasks."""
from __future__ import annotations

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from rlshape.envs._rollout import split_episodes


def reached_and_stayed(is_success: torch.Tensor) -> bool:
    """True when the per-step success flags of one episode (time along the first
    dimension) become true at some step and stay true to the end (§5.2)."""
    flags = is_success.reshape(is_success.shape[0], -1).any(-1).bool()
    if not bool(flags.any()):
        return False
    first = int(flags.nonzero()[0])
    return bool(flags[first:].all())


@torch.no_grad()
def evaluate(
    env: EnvBase,
    policy: TensorDictModuleBase,
    *,
    num_episodes: int,
    max_steps: int,
) -> dict[str, float]:
    """Run ``num_episodes`` deterministic episodes of at most ``max_steps`` steps.

    A batched env (``env.batch_size = [B]``) runs ``B`` episodes per rollout.
    An episode succeeds when it reaches the goal set and stays in it until the
    end (§5.2): ``("next", "is_success")`` holds on every step from the first one
    where it holds to the last (see :func:`reached_and_stayed`).

    Returns:
        ``{"success": mean success, "return": mean undiscounted return,
        "length": mean steps spent outside the goal set}``.
    """
    successes, returns, lengths = [], [], []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        while len(returns) < num_episodes:
            rollout = env.rollout(max_steps, policy, break_when_any_done=False)
            for traj in split_episodes(env, rollout):
                reward = traj["next", "reward"]
                successes.append(float(reached_and_stayed(traj["next", "is_success"])))
                returns.append(float(reward.sum()))
                lengths.append(float((reward < 0).sum()))
    n = num_episodes
    return {
        "success": sum(successes[:n]) / n,
        "return": sum(returns[:n]) / n,
        "length": sum(lengths[:n]) / n,
    }


__all__ = ["evaluate", "reached_and_stayed"]
