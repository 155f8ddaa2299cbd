"""Choosing k from the Φ–σ² curve at the exploration noise (thesis §5.4, automated).

The thesis picks k (eq 4.1 / 4.2) by looking at the Φ–σ² curve: Φ must fall
noticeably over the perturbations the exploring policy makes, or shaping cannot
pull it back towards the demonstrations; and its drop must not swamp the task's
returns. :func:`action_noise_drop` measures that fall at the exploration noise,

    Δ(σ) = E_D[Φ/k(s_d, a_d)] − E_{D,ε}[Φ/k(s_d, clip(a_d + σ ε))],  ε ~ N(0, I),

and :func:`auto_scale` sets k so that the shaped drop k·Δ is a fixed fraction
``target`` of the return scale 1/(1 − γ) of a −1-per-step task:

    k = target / ((1 − γ) · Δ(σ_explore)).

``rule="gradient"`` (not in the thesis) bounds the slope instead of the drop.
:func:`action_noise_gradient` measures the mean action-gradient of Φ where the
exploring policy acts,

    G(σ) = E_{D,ε}[‖∇ₐ Φ/k(s_d, clip(a_d + σ ε))‖₂],

and k = ``gradient_target`` / G(σ_explore): one unit of action changes k·Φ by
about ``gradient_target`` reward units, the size of a −1-per-step task's own value
differences. The critic has to represent Q − k·Φ; where ‖∇ₐ k·Φ‖ is far above the
true ‖∇ₐQ‖ its fitting error swamps the task's signal, and the actor follows the
error (``benchmarks/results/levers/README.md``, "Dose-response in k").

The TD3 recipe uses ``rule="gradient"`` by default (``potential.auto_scale.rule``
in ``recipes/config/td3_shaping.yaml``; measured in
``benchmarks/results/sample_efficiency_gradk/``); :func:`auto_scale`'s own default
stays the thesis's drop rule.
"""
from __future__ import annotations

import warnings

import torch
from tensordict import TensorDictBase

from .base import check_demos

#: the ways :func:`auto_scale` can choose k (``rule=``)
AUTO_SCALE_RULES: tuple[str, ...] = ("drop", "gradient")


def _noisy_demo_pairs(potential, demos: TensorDictBase, sigma: float, num_samples: int = 2048,
                      seed: int = 0, low: float = -1.0, high: float = 1.0):
    """``num_samples`` demo pairs drawn with ``seed``: (states, actions, actions +
    N(0, σ²) clipped to ``[low, high]``)."""
    if sigma <= 0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    obs, act = check_demos(demos, potential.observation_dim, potential.action_dim)
    gen = torch.Generator().manual_seed(seed)
    idx = torch.randint(obs.shape[0], (num_samples,), generator=gen)
    obs, act = obs[idx], act[idx]
    noisy = (act + sigma * torch.randn(act.shape, generator=gen)).clamp(low, high)
    return obs, act, noisy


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
    obs, act, noisy = _noisy_demo_pairs(potential, demos, sigma, num_samples, seed, low, high)
    on = potential.potential(obs, act, scale=None).mean()
    off = potential.potential(obs, noisy, scale=None).mean()
    return float(on - off)


def action_noise_gradient(potential, demos: TensorDictBase, sigma: float, **kwargs) -> float:
    """G(σ): mean ‖∇ₐ Φ/k‖₂ of the *unscaled* potential at the demo states with
    the demo actions plus Gaussian noise of std ``sigma`` (raw action units,
    clipped); ``kwargs`` (``num_samples``, ``seed``, ``low``, ``high``) as for
    :func:`action_noise_drop`."""
    obs, _, noisy = _noisy_demo_pairs(potential, demos, sigma, **kwargs)
    with torch.enable_grad():
        noisy.requires_grad_(True)
        phi = potential.potential(obs, noisy, scale=None)
        (grad,) = torch.autograd.grad(phi.sum(), noisy)
    return float(grad.norm(dim=-1).mean())


def auto_scale(
    potential,
    demos: TensorDictBase,
    *,
    exploration_noise: float,
    gamma: float,
    target: float = 0.2,
    rule: str = "drop",
    gradient_target: float = 1.0,
    **kwargs,
) -> float:
    """Choose k, set it on ``potential`` (``potential.scale = k``) and return it.

    ``rule="drop"`` (the thesis's Φ–σ² reading, §5.4): k = ``target`` /
    ((1 − γ) Δ(``exploration_noise``)). ``rule="gradient"``: k =
    ``gradient_target`` / G(``exploration_noise``) (module docstring).
    ``kwargs`` go to :func:`action_noise_drop` / :func:`action_noise_gradient`.
    If Φ does not fall (Δ ≤ 0), or is flat (G ≈ 0), under the exploration noise
    no k can make it useful: a ``UserWarning`` says so and k = 1 is kept.

    Examples:
        >>> from rlshape.envs import expert_demos
        >>> from rlshape.potentials import FlowPotential
        >>> demos = expert_demos("reach2d", 4)
        >>> phi = FlowPotential(2, 2, num_transforms=1, hidden_features=[16])
        >>> _ = phi.fit(demos, epochs=20, progress=False)
        >>> k = auto_scale(phi, demos, exploration_noise=0.2, gamma=0.95, rule="gradient")
        >>> k > 0 and phi.scale == k
        True
    """
    if not 0 < gamma < 1:
        raise ValueError(f"gamma must be in (0, 1), got {gamma}")
    if target <= 0:
        raise ValueError(f"target must be > 0, got {target}")
    if rule not in AUTO_SCALE_RULES:
        raise ValueError(f"rule must be one of {AUTO_SCALE_RULES}, got {rule!r}")
    if rule == "gradient":
        if not gradient_target > 0:
            raise ValueError(f"gradient_target must be > 0, got {gradient_target}")
        value = action_noise_gradient(potential, demos, exploration_noise, **kwargs)
        what = f"is flat where the exploring policy acts (mean ‖∇ₐΦ‖ = {value:.3g}"
    else:
        value = action_noise_drop(potential, demos, exploration_noise, **kwargs)
        what = f"does not fall when the demo actions get the exploration noise (Δ = {value:.3g}"
    if not value > 1e-6:
        warnings.warn(
            f"the potential {what} at σ = {exploration_noise}); shaping cannot pull the "
            "policy towards the demos. Check its Φ–σ² curve (potential_vs_noise); using k = 1",
            UserWarning, stacklevel=2,
        )
        k = 1.0
    else:
        k = gradient_target / value if rule == "gradient" else target / ((1.0 - gamma) * value)
    potential.scale = k
    return k


__all__ = ["AUTO_SCALE_RULES", "action_noise_drop", "action_noise_gradient", "auto_scale"]
