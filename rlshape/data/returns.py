"""Discounted returns of logged episodes: a lower bound on Q* for the critic.

In a deterministic task the return a demonstration actually collected from
``(s_t, a_t)`` is achievable, so it bounds the optimal value from below,

    Q*(s_t, a_t) ≥ G_t = Σ_{i ≥ 0} γ^i r_{t+i},

and with a tail the episode did not show bounded by the worst case (every
later step at ``r_min``, i.e. ``r_min / (1 − γ)``) the bound holds whatever
the demonstrator would have done next (He et al. 2017, "optimality
tightening"; Oh et al. 2018, self-imitation). :func:`discounted_returns`
computes ``G_t`` per demo transition; the TD3 loss can then raise its target
to it (:meth:`rlshape.objectives.fused_td3.FusedTD3.set_return_bound`).
Because ``G_t ≤ Q*``, the fixed point Q* is unchanged: a true bound only cuts
off the critic's underestimates early on, where the sparse reward has not
propagated yet.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase

#: the key under which transitions carry their lower bound on Q_tot
RETURN_BOUND_KEY = "return_lower_bound"
__all__ = ["RETURN_BOUND_KEY", "discounted_returns"]


def discounted_returns(transitions: TensorDictBase, gamma: float, *,
                       tail_value: float) -> torch.Tensor:
    """``G_t`` of every transition ``[N]`` of logged episodes: ``[N, 1]``.

    Episodes are told apart by the ``"episode"`` entry and ordered by
    ``"step"`` when those exist, else the rows are taken in order and an
    episode ends at ``("next", "done")``. Within an episode
    ``G_t = r_t + γ·(1 − terminated_t)·G_{t+1}``; after its last row (truncated
    or cut off) ``G = r + γ·(1 − terminated)·tail_value``.

    Args:
        transitions: ``("next", "reward")``, ``("next", "terminated")`` (and
            ``("next", "done")`` without an ``"episode"`` entry), ``[N]``.
        gamma: discount in ``[0, 1)``.
        tail_value: the value assumed after an episode's last row, e.g. the
            worst case ``r_min / (1 − γ)`` for a valid lower bound.
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma={gamma} must be in [0, 1)")
    if transitions.ndim != 1 or transitions.shape[0] == 0:
        raise ValueError(f"discounted_returns needs a non-empty 1-D batch of transitions, got "
                         f"batch size {tuple(transitions.shape)}")
    reward = transitions.get(("next", "reward")).reshape(-1).double()
    terminated = transitions.get(("next", "terminated")).reshape(-1).bool()
    if not bool(torch.isfinite(reward).all()):
        raise ValueError("discounted_returns: the rewards hold NaN or inf")
    n = reward.shape[0]
    if "episode" in transitions.keys():
        episode = transitions.get("episode").reshape(-1)
        step = (transitions.get("step").reshape(-1) if "step" in transitions.keys()
                else torch.arange(n))
        order = torch.argsort(episode * (int(step.max()) + 1) + step)
        last = torch.ones(n, dtype=torch.bool)
        last[:-1] = episode[order][1:] != episode[order][:-1]
    else:
        order = torch.arange(n)
        last = transitions.get(("next", "done")).reshape(-1).bool().clone()
        last[-1] = True
    out = torch.empty(n, dtype=torch.float64)
    following = float(tail_value)
    for j in range(n - 1, -1, -1):  # backwards through the ordered rows
        i = int(order[j])
        after = float(tail_value) if bool(last[j]) else following
        following = float(reward[i]) + (0.0 if bool(terminated[i]) else gamma * after)
        out[i] = following
    return out.to(transitions.get(("next", "reward")).dtype).reshape(n, 1)
