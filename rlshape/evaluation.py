"""Deterministic policy evaluation on the sparse-reward tasks."""
from __future__ import annotations

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from rlshape.envs._rollout import split_episodes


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
    An episode succeeds when ``("next", "is_success")`` holds on its last step
    (the thesis's "reaches and stays in the goal set until the end", §5.2).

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
                successes.append(float(traj["next", "is_success"].reshape(-1)[-1]))
                returns.append(float(reward.sum()))
                lengths.append(float((reward < 0).sum()))
    n = num_episodes
    return {
        "success": sum(successes[:n]) / n,
        "return": sum(returns[:n]) / n,
        "length": sum(lengths[:n]) / n,
    }


__all__ = ["evaluate"]
