"""Inputs of the learned potentials: demo validation and the (s, a) normaliser.

* :func:`check_demos` — a demonstration TensorDict's ``(observation, action)``, or a
  ``ValueError`` that names the problem (missing keys, shapes, NaN/inf, empty set).
* :class:`InputNormalizer` — demo mean/std normalisation of (s, a), clipped to
  ``±clip`` std (as the thesis's original code did). Its statistics are
  buffers, so they travel with ``state_dict``.
"""
from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn, Tensor

from rlshape.data.validation import validate_demos

__all__ = ["InputNormalizer", "check_demos"]


def check_demos(
    demos: TensorDictBase, observation_dim: int, action_dim: int, *, where: str | None = None,
    action_low: Any = None, action_high: Any = None,
) -> tuple[Tensor, Tensor]:
    """Validate a demonstration TensorDict and return ``(observation, action)``.

    The checks are :func:`rlshape.data.validate_demos`'s (the one demo validator):
    not a TensorDict, missing keys, empty, wrong batch rank, wrong feature sizes,
    non-finite values, and (when the bounds are given) actions outside the action box
    each raise a ``ValueError`` that names the problem.
    """
    validate_demos(demos, observation_dim=observation_dim, action_dim=action_dim, where=where,
                   action_low=action_low, action_high=action_high)
    return demos.get("observation"), demos.get("action")


def _check_sizes(obs: Tensor, act: Tensor, observation_dim: int, action_dim: int) -> None:
    if obs.ndim == 0 or obs.shape[-1] != observation_dim:
        raise ValueError(
            f"observation has feature size {tuple(obs.shape)[-1:]} but the potential "
            f"expects observation_dim={observation_dim} (shape {tuple(obs.shape)})"
        )
    if act.ndim == 0 or act.shape[-1] != action_dim:
        raise ValueError(
            f"action has feature size {tuple(act.shape)[-1:]} but the potential "
            f"expects action_dim={action_dim} (shape {tuple(act.shape)})"
        )


class InputNormalizer(nn.Module):
    """x = concat(clip((s − μ_s)/σ_s), clip((a − μ_a)/σ_a)), clip at ``±clip``.

    Statistics come from the demos (:meth:`fit`), with floors on the spreads:
    σ_s = max(std, ``obs_std_floor``) and σ_a = max(std, ``action_std_floor``). The
    floors matter: a state feature that barely moves in the demos (peg2d's y, which
    sways 0.2 mm) would otherwise be measured in units of that sway, so any policy
    state a millimetre off would sit at the clip box and Φ would saturate there
    (the thesis's original code floored σ at 0.01 for the same reason).
    Clipping keeps every downstream network inside a bounded box, which is what
    makes Φ finite for any finite or infinite input (NaN stays NaN).
    """

    def __init__(self, observation_dim: int, action_dim: int, clip: float = 5.0, *,
                 obs_std_floor: float = 0.01, action_std_floor: float = 0.1) -> None:
        super().__init__()
        self.clip = float(clip)
        self.obs_std_floor = float(obs_std_floor)
        self.action_std_floor = float(action_std_floor)
        self.register_buffer("obs_loc", torch.zeros(observation_dim))
        self.register_buffer("obs_scale", torch.ones(observation_dim))
        self.register_buffer("act_loc", torch.zeros(action_dim))
        self.register_buffer("act_scale", torch.ones(action_dim))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    @torch.no_grad()
    def fit(self, obs: Tensor, act: Tensor) -> None:
        for x, loc, scale, floor in ((obs, self.obs_loc, self.obs_scale, self.obs_std_floor),
                                     (act, self.act_loc, self.act_scale, self.action_std_floor)):
            x = x.to(loc)
            std = x.std(0, unbiased=False) if x.shape[0] > 1 else torch.zeros_like(loc)
            loc.copy_(x.mean(0))
            if floor > 0:
                scale.copy_(std.clamp_min(floor))
            else:  # no floor: a feature without spread is centred, not blown up
                scale.copy_(torch.where(std > 1e-6, std, torch.ones_like(std)))
        self.fitted.fill_(True)

    def forward(self, obs: Tensor, act: Tensor) -> Tensor:
        obs = ((obs - self.obs_loc) / self.obs_scale).clamp(-self.clip, self.clip)
        act = ((act - self.act_loc) / self.act_scale).clamp(-self.clip, self.clip)
        return torch.cat([obs, act], -1)

    def log_abs_det(self) -> Tensor:
        """log|det ∂x/∂(s,a)| = −Σ log σ (inside the clip box)."""
        return -(self.obs_scale.log().sum() + self.act_scale.log().sum())
