"""Inputs of the learned potentials: demo validation and the (s, a) normaliser.

* :func:`check_demos` — a demonstration TensorDict's ``(observation, action)``, or a
  ``ValueError`` that names the problem (missing keys, shapes, NaN/inf, empty set).
* :class:`InputNormalizer` — demo mean/std normalisation of (s, a), clipped to
  ``±clip`` std (as the thesis's original code did, DESIGN §6). Its statistics are
  buffers, so they travel with ``state_dict``.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import nn, Tensor

__all__ = ["InputNormalizer", "check_demos"]


def check_demos(
    demos: TensorDictBase, observation_dim: int, action_dim: int
) -> tuple[Tensor, Tensor]:
    """Validate a demonstration TensorDict and return ``(observation, action)``.

    Raises ``ValueError`` naming the problem: not a TensorDict, missing keys, empty,
    wrong batch rank, wrong feature sizes, non-finite values.
    """
    if not isinstance(demos, TensorDictBase):
        raise ValueError(
            f"demos must be a TensorDict with keys 'observation' and 'action', "
            f"got {type(demos).__name__}"
        )
    missing = [k for k in ("observation", "action") if k not in demos.keys()]
    if missing:
        raise ValueError(f"demos is missing key(s) {missing}; it has {list(demos.keys())}")
    obs, act = demos.get("observation"), demos.get("action")
    if obs.ndim != 2 or act.ndim != 2:
        raise ValueError(
            "demos must have batch dims [N]: expected 'observation' [N, obs_dim] and "
            f"'action' [N, act_dim], got {tuple(obs.shape)} and {tuple(act.shape)}"
        )
    if obs.shape[0] == 0:
        raise ValueError("demos is empty (0 state-action pairs)")
    if obs.shape[0] != act.shape[0]:
        raise ValueError(
            f"'observation' has {obs.shape[0]} rows but 'action' has {act.shape[0]}"
        )
    _check_sizes(obs, act, observation_dim, action_dim)
    for key, value in (("observation", obs), ("action", act)):
        if not value.is_floating_point():
            raise ValueError(f"demos[{key!r}] must be floating point, got {value.dtype}")
        if not torch.isfinite(value).all():
            bad = int((~torch.isfinite(value)).any(-1).sum())
            raise ValueError(f"demos[{key!r}] contains NaN or inf values ({bad} rows)")
    return obs, act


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
    (the thesis's original code floored σ at 0.01 for the same reason, DESIGN §6).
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
