"""Choosing k from the Φ–σ² curve at the exploration noise (thesis §5.4, automated).

The thesis picks k (eq 4.1 / 4.2) by looking at the Φ–σ² curve: Φ must fall
noticeably over the perturbations the exploring policy makes, or shaping cannot
pull it back towards the demonstrations; and its drop must not swamp the task's
returns. :func:`action_noise_drop` measures that fall at the exploration noise,

    Δ(σ) = E_D[Φ/k(s_d, a_d)] − E_{D,ε}[Φ/k(s_d, clip(a_d + σ ε))],  ε ~ N(0, I),

and :func:`auto_scale` sets k so that the shaped drop k·Δ is a fixed fraction
``target`` of the return scale 1/(1 − γ) of a −1-per-step task:

    k = target / ((1 − γ) · Δ(σ_explore)).
"""
from __future__ import annotations

import warnings

import torch
from tensordict import TensorDictBase

from .base import check_demos


@torch.no_grad()
def action_noise_drop(
    potential,
    demos: TensorDictBase,
    sigma: float,
    *,
    num_samples: int = 2048,
    seed: int = 0,
    low: float = -1.0,
    high: float = 1.0,
) -> float:
    """Δ(σ): fall of the *unscaled* potential when the demo actions get Gaussian
    noise of std ``sigma`` (raw action units, clipped to ``[low, high]``); the
    states are left as demonstrated. Positive for a potential that prefers the
    demonstrated actions."""
    if sigma <= 0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    obs, act = check_demos(demos, potential.observation_dim, potential.action_dim)
    gen = torch.Generator().manual_seed(seed)
    idx = torch.randint(obs.shape[0], (num_samples,), generator=gen)
    obs, act = obs[idx], act[idx]
    noisy = (act + sigma * torch.randn(act.shape, generator=gen)).clamp(low, high)
    on = potential.potential(obs, act, scale=None).mean()
    off = potential.potential(obs, noisy, scale=None).mean()
    return float(on - off)


def auto_scale(
    potential,
    demos: TensorDictBase,
    *,
    exploration_noise: float,
    gamma: float,
    target: float = 0.2,
    **kwargs,
) -> float:
    """k = ``target`` / ((1 − γ) Δ(``exploration_noise``)), set on ``potential``
    (``potential.scale = k``) and returned. ``kwargs`` go to
    :func:`action_noise_drop`. If Φ does not fall under the exploration noise
    (Δ ≤ 0) no k can make it useful: a ``UserWarning`` says so and k = 1 is kept."""
    if not 0 < gamma < 1:
        raise ValueError(f"gamma must be in (0, 1), got {gamma}")
    if target <= 0:
        raise ValueError(f"target must be > 0, got {target}")
    drop = action_noise_drop(potential, demos, exploration_noise, **kwargs)
    if not drop > 1e-6:
        warnings.warn(
            f"the potential does not fall when the demo actions get the exploration noise "
            f"(Δ = {drop:.3g} at σ = {exploration_noise}); shaping cannot pull the policy "
            "towards the demos. Check its Φ–σ² curve (potential_vs_noise); using k = 1",
            UserWarning, stacklevel=2,
        )
        k = 1.0
    else:
        k = target / ((1.0 - gamma) * drop)
    potential.scale = k
    return k


__all__ = ["action_noise_drop", "auto_scale"]
