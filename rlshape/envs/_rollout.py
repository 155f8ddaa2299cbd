"""Shared rollout helper that turns a scripted expert into a demo TensorDict."""
from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase


def split_episodes(env: EnvBase, rollout: TensorDictBase) -> list[TensorDictBase]:
    """The episodes of an ``env.rollout(...)`` of an unbatched or ``[B]``-batched env,
    each cut after its first ``("next", "done")`` (kept whole if it never ends)."""
    rollout = rollout.reshape(env.batch_size.numel(), -1) if env.batch_size else rollout.unsqueeze(0)
    episodes = []
    for traj in rollout.unbind(0):
        done = traj["next", "done"].reshape(traj.shape[0])
        end = int(done.nonzero()[0]) + 1 if done.any() else traj.shape[0]
        episodes.append(traj[:end])
    return episodes


def collect_demos(
    env: EnvBase,
    policy: Callable[[TensorDictBase], TensorDictBase],
    num_episodes: int,
    *,
    max_steps: int,
    only_success: bool = True,
    max_attempts: int | None = None,
) -> tuple[TensorDictBase, float]:
    """Roll ``policy`` in ``env`` until ``num_episodes`` episodes are kept.

    ``env`` may be unbatched or have one batch dimension ``[B]`` (a batched env
    rolls ``B`` episodes at a time). An episode counts as a success when
    ``("next", "is_success")`` is true on its last step (the thesis's "reaches
    and stays in the goal set until the end of the episode", §5.2). Only the
    steps up to and including the first ``done`` are kept.

    Returns:
        ``(demos, success_rate)``: a TensorDict ``[N]`` with the rollout keys plus
        ``"episode"`` (int64 episode index) and ``"step"`` (int64 time index), and
        the fraction of attempted episodes the expert completed.
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}")
    max_attempts = max_attempts if max_attempts is not None else 5 * num_episodes + 10
    episodes: list[TensorDictBase] = []
    attempts = successes = 0
    while len(episodes) < num_episodes and attempts < max_attempts:
        rollout = env.rollout(
            max_steps, policy=policy, break_when_any_done=False, auto_reset=True
        )
        for traj in split_episodes(env, rollout):
            attempts += 1
            success = bool(traj["next", "is_success"].reshape(-1)[-1])
            successes += int(success)
            if success or not only_success:
                episodes.append(traj)
            if len(episodes) == num_episodes or attempts >= max_attempts:
                break
    success_rate = successes / max(attempts, 1)
    if len(episodes) < num_episodes:
        raise RuntimeError(
            f"the scripted expert succeeded on only {successes}/{attempts} episodes; "
            f"could not collect {num_episodes} successful ones "
            "(pass only_success=False to keep failed episodes)"
        )
    for i, ep in enumerate(episodes):
        n = ep.shape[0]
        ep.set("episode", torch.full((n,), i, dtype=torch.int64))
        ep.set("step", torch.arange(n, dtype=torch.int64))
    demos = torch.cat(episodes, 0)
    keep = ["observation", "action", "episode", "step",
            ("next", "observation"), ("next", "reward"), ("next", "done"),
            ("next", "terminated"), ("next", "truncated"), ("next", "is_success"),
            "demo_keep"]  # an expert's per-step mask of pairs to keep (pegs' push-away)
    return demos.select(*[k for k in keep if k in demos.keys(True)]), success_rate
